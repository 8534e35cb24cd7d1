"""The simulated arm's protective stop: contact *force* and pushed objects, as a real UR5e sees them.

A UR arm does not stop on contact as such: it stops when the external force it senses exceeds its
limit. The UR5 user manual (Universal Robots, UR5 User Manual v3.x, section 1 "Safety", risk
assessment list: "High level software generates a protective stop if the robot hits something.
This stop force limit is lower than 150 N") and the e-Series safety configuration (Force Limit,
factory default 150 N in Normal mode, detection tolerance 25 N; UR5e User Manual, "Configurable
Safety Functions") give the default :attr:`ProtectiveStopConfig.force_limit_n` of 150 N. The force
is the summed normal force of every robot contact with the table or an object; contacts of the
closed gripper with the object it holds are the grip itself (internal to tool and object, not an
external force on the arm) and do not count.

Force alone misses what matters for glass on a table: a light glass pushed over needs far less
than 150 N. So an object that the robot touched during a motion and that has moved since the
motion started by more than a displacement or tilt limit also stops the motion: the grasp target
gets room to be nudged by a finger pad (``target_*``), any other object much less (``other_*``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from transcg.geometry import vector_angles


@dataclass(frozen=True)
class ProtectiveStopConfig:
    """Limits of the protective stop (newtons, metres, degrees).

    Attributes:
        force_limit_n: summed normal force of the robot's external contacts that stops a motion
            (UR default 150 N, see the module docstring).
        target_shift_m, target_tilt_deg: how far the grasp target may be pushed (origin shift,
            tilt of its z axis) by the open gripper during one motion.
        other_shift_m, other_tilt_deg: the same for the table's other objects.
    """

    force_limit_n: float = 150.0
    target_shift_m: float = 0.03
    target_tilt_deg: float = 20.0
    other_shift_m: float = 0.01
    other_tilt_deg: float = 10.0

    def __post_init__(self) -> None:
        for name in ("force_limit_n", "target_shift_m", "target_tilt_deg", "other_shift_m",
                     "other_tilt_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ProtectiveStopConfig.{name} must be > 0, got {getattr(self, name)}")


def _object_id(body: str) -> int | None:
    return int(body[3:]) if body.startswith("obj") and body[3:].isdigit() else None


def _tilt_deg(R0: np.ndarray, R1: np.ndarray) -> float:
    return float(np.degrees(vector_angles(R0[:, 2], R1[:, 2])))


class ContactMonitor:
    """Watches one motion: peak external force, bodies touched, and the stop rule.

    Args:
        world: a robot world (``robot_contact_forces``, ``object_pose``, ``object_ids``,
            ``is_gripper_body``).
        config: the limits.
        target: object id the grasp aims at (``None``: every object gets the ``other_*`` limits).
        closed: whether the gripper is closed on an object (its contacts are then the grip).
    """

    def __init__(self, world, config: ProtectiveStopConfig, target: int | None, closed: bool):
        self._world, self._config = world, config
        self._target, self._closed = target, closed
        self._start = {k: world.object_pose(k) for k in world.object_ids}
        self.peak_force_n = 0.0
        self.gripper_force_n = 0.0  # the gripper's summed contact force at the last check, N
        self.touched: dict[tuple[str, str], float] = {}  # (link, body) -> its peak force, N

    def check(self) -> tuple[str, str] | None:
        """``(contact "link <-> body", reason)`` if the motion must stop now, else ``None``."""
        total, gripper, now = 0.0, 0.0, {}
        for link, body, force in self._world.robot_contact_forces():
            if self._closed and self._world.is_gripper_body(link) and body != "table":
                continue  # the grip on the held object
            total += force
            gripper += force if self._world.is_gripper_body(link) else 0.0
            now[(link, body)] = now.get((link, body), 0.0) + force
        self.gripper_force_n = gripper
        for pair, force in now.items():
            self.touched[pair] = max(self.touched.get(pair, 0.0), force)
        self.peak_force_n = max(self.peak_force_n, total)
        if total > self._config.force_limit_n:
            link, body = max(now, key=now.get)
            return f"{link} <-> {body}", f"contact force {total:.0f} N > {self._config.force_limit_n:.0f} N"
        return self._pushed()

    def _pushed(self) -> tuple[str, str] | None:
        c = self._config
        for (link, body) in self.touched:
            oid = _object_id(body)
            if oid is None or oid not in self._start or oid not in self._world.object_ids:
                continue
            T0, T1 = self._start[oid], self._world.object_pose(oid)
            shift, tilt = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])), _tilt_deg(T0[:3, :3], T1[:3, :3])
            is_target = oid == self._target
            max_shift = c.target_shift_m if is_target else c.other_shift_m
            max_tilt = c.target_tilt_deg if is_target else c.other_tilt_deg
            if shift > max_shift or tilt > max_tilt:
                who = "target" if is_target else "object"
                return (f"{link} <-> {body}", f"{who} pushed {1000 * shift:.0f} mm / {tilt:.0f} deg "
                                              f"(limits {1000 * max_shift:.0f} mm / {max_tilt:.0f} deg)")
        return None

    def bodies(self) -> tuple[str, ...]:
        """Every ``"link <-> body"`` touched during the motion, strongest first."""
        return tuple(f"{l} <-> {b}" for (l, b), _ in sorted(self.touched.items(), key=lambda kv: -kv[1]))
