"""Execute one GraspNet-convention grasp with any ``Rig`` (simulated or real).

Written only against ``grasping.device_protocols``: the plan is pre-grasp (``pregrasp_m`` back along the
approach), straight approach, close, lift ``lift_m`` straight up in the world, hold ``hold_s``,
then check that the gripper still holds something. The result is a :class:`GraspOutcome` value;
exceptions are only raised for malformed input.

Grasp frame (docs/architecture.md#frames-and-units): x = approach, y = closing, z = x × y; the grasp translation is the
fingertip centre of a zero-depth grasp and ``depth`` pushes the gripper further along x, so the
TCP goal is ``T_frame_grasp @ Trans(depth, 0, 0)``. The arm's TCP uses the same axes, so the
goal is sent unchanged (or turned by pi about x, the gripper's symmetry, whichever is closer to
the current wrist orientation).

Optional capabilities (small Protocols, used when the devices offer them):
``ReachCheck.reachable(T_base_tcp)`` on the arm, ``Waiter.wait(duration_s)`` on the arm
(otherwise ``time.sleep``), ``HeldObjectSensor.held_object()`` on the gripper (which object id
was lifted), ``PreShape.open_to(width_m)`` on the gripper (open only to the grasp width plus
``preshape_margin_m`` instead of fully, so narrow cups and clutter leave room for the fingers),
``GuardedMove.move_until_contact(...)`` on the arm (``guarded_retry_m``: after a close on nothing,
the gripper opens and approaches up to that much deeper, stopping at its first contact force, and
closes again; an arm without it is an error when the option is set, not a silent plain attempt),
``OneSidedContact.one_sided_contact()`` on the gripper (``guarded_recenter_m``: which way to move
over when the guarded approach stopped on one finger only; with it, such a stop also records the
touching pad's tip as ``details["touch_world"]``, a point of the object's real surface that a
planner can use on its next try, ``grasping.touch``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from grasping.device_protocols import MotionResult, Rig
from grasping.grasp_group import Grasp, approach_offset, rotation_angles
from grasping.robot_model import PAD_TIP_ADVANCE_M

KINDS = ("success", "unreachable", "collision", "empty", "slipped")


@runtime_checkable
class ReachCheck(Protocol):
    def reachable(self, T_base_tcp: np.ndarray) -> bool: ...


@runtime_checkable
class Waiter(Protocol):
    def wait(self, duration_s: float) -> None: ...


@runtime_checkable
class HeldObjectSensor(Protocol):
    def held_object(self) -> int | None: ...


@runtime_checkable
class PreShape(Protocol):
    def open_to(self, width_m: float) -> float: ...


@runtime_checkable
class GuardedMove(Protocol):
    def move_until_contact(self, T_base_tcp: np.ndarray, speed_mps: float, accel_mps2: float,
                           force_n: float) -> MotionResult: ...


@runtime_checkable
class OneSidedContact(Protocol):
    def one_sided_contact(self) -> np.ndarray | None: ...


#: How much wider than the grasp the fingers open before the approach (total, metres): room for
#: the pads' placement error without sweeping through the neighbours. The planner checks the
#: fingers at this opening (``grasping.pipeline.fingers_clear``).
PRESHAPE_MARGIN_M = 0.02


@dataclass(frozen=True)
class ExecuteConfig:
    """Parameters of one grasp attempt (metres, seconds, newtons)."""

    pregrasp_m: float = 0.10
    lift_m: float = 0.15
    hold_s: float = 2.0
    transit_speed_mps: float = 0.25
    approach_speed_mps: float = 0.10
    accel_mps2: float = 0.5
    force_n: float = 40.0
    close_speed_mps: float = 0.10
    min_width_m: float = 0.002
    preshape_margin_m: float | None = PRESHAPE_MARGIN_M  # None: always open fully
    #: A guarded retry: when the close finds nothing, open, approach up to this much deeper along
    #: the approach, stop where the gripper first feels ``guard_force_n``, back off ``guard_backoff_m``
    #: (never above the first try; the pad tips advance as the fingers close, so closed where they
    #: touched they press into what stopped them) and close again. A grasp planned short of the
    #: object by a depth error then still reaches it, while one planned right is executed exactly as
    #: without the option (going past every grasp to the first contact moved the pads off the necks
    #: the planner chose: the oracle fell from 97 % to 73 %; issue 27, docs/trials.md#planner-options).
    #: None: one close (Table V's).
    guarded_retry_m: float | None = None
    guard_force_n: float = 5.0
    guard_backoff_m: float = PAD_TIP_ADVANCE_M
    #: A guarded approach: the move from the pre-grasp to the grasp stops where the gripper first
    #: feels this force (N); stopped short of the goal, the arm backs off ``guard_backoff_m`` and
    #: closes there. A grasp that a depth error put behind the object's near surface then closes at
    #: that surface instead of pushing the fingers into it until the protective stop; an approach
    #: that touches nothing runs as without the option. None: Table V's approach.
    guarded_approach_n: float | None = None
    #: With the guarded approach: when it stopped short with one finger only on something (that pad
    #: landed on the object's top or rim while the other passed beside it: the grasp is off centre,
    #: as a depth error along a ray that is not the approach puts it), back up to the pre-grasp, move
    #: over this far along the closing axis towards that finger, so that it passes beyond the
    #: object's edge, and approach again, guarded, once; then close as usual.
    #: Needs a gripper that tells which finger touches (``OneSidedContact``). None: no second approach.
    guarded_recenter_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("pregrasp_m", "lift_m", "transit_speed_mps", "approach_speed_mps",
                     "accel_mps2", "force_n", "close_speed_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExecuteConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.hold_s < 0 or self.min_width_m < 0:
            raise ValueError("ExecuteConfig.hold_s and min_width_m must be >= 0")
        if self.guarded_retry_m is not None and not (
                self.guarded_retry_m >= 0 and self.guard_force_n > 0 and self.guard_backoff_m >= 0):
            raise ValueError(f"ExecuteConfig: need guarded_retry_m >= 0 (or None), guard_force_n > 0 and "
                             f"guard_backoff_m >= 0, got {self.guarded_retry_m}, {self.guard_force_n}, "
                             f"{self.guard_backoff_m}")
        if self.guarded_recenter_m is not None and not (self.guarded_approach_n is not None
                                                         and 0 < self.guarded_recenter_m <= 0.05):
            raise ValueError(f"ExecuteConfig.guarded_recenter_m must be in (0, 0.05] m and needs guarded_approach_n, "
                             f"got {self.guarded_recenter_m} with guarded_approach_n={self.guarded_approach_n}")
        if self.guarded_approach_n is not None and not (self.guarded_approach_n > 0 and self.guard_backoff_m >= 0):
            raise ValueError(f"ExecuteConfig: need guarded_approach_n > 0 (or None) and guard_backoff_m >= 0, "
                             f"got {self.guarded_approach_n}, {self.guard_backoff_m}")

    @property
    def guarded(self) -> bool:
        """Whether an option needs the arm's guarded move (``GuardedMove``)."""
        return self.guarded_retry_m is not None or self.guarded_approach_n is not None


@dataclass(frozen=True)
class GraspOutcome:
    """Result of one attempt.

    Attributes:
        success: the object is above the table and between the fingers after the hold.
        kind: one of ``KINDS``.
        details: stage reached, motion messages, final width (m), goal pose, ...
        object_id: id of the lifted object when the gripper can tell, else ``None``.
    """

    success: bool
    kind: str
    details: dict = field(default_factory=dict)
    object_id: int | None = None


def tcp_goal(rig: Rig, grasp: Grasp, pregrasp_m: float) -> np.ndarray | None:
    """The world TCP pose (4×4) to send for a world-frame ``grasp``, or ``None`` if unreachable.

    The grasp and its π-about-x twin (the gripper's symmetry) are both tried: reachable ones
    first (the goal and its pre-grasp ``pregrasp_m`` back, when the arm offers ``ReachCheck``),
    then the smaller wrist turn from the current orientation.
    """
    T_base_world = np.linalg.inv(rig.T_world_base)
    R_now = rig.arm.tcp_pose()[:3, :3]
    options = []
    for T in (grasp.tcp_pose(), grasp.flipped().tcp_pose()):
        T_base = T_base_world @ T
        if isinstance(rig.arm, ReachCheck) and not (
                rig.arm.reachable(T_base) and rig.arm.reachable(T_base @ approach_offset(-pregrasp_m))):
            continue
        turn = float(rotation_angles(R_now, T_base[:3, :3]))
        options.append((turn, T))
    return min(options, key=lambda o: o[0])[1] if options else None


def _preshape(rig: Rig, width_m: float, config: ExecuteConfig) -> None:
    if config.preshape_margin_m is not None and isinstance(rig.gripper, PreShape):
        rig.gripper.open_to(width_m + config.preshape_margin_m)
    else:
        rig.gripper.open()


def _wait(rig: Rig, duration_s: float) -> None:
    if isinstance(rig.arm, Waiter):
        rig.arm.wait(duration_s)
    else:
        time.sleep(duration_s)


def _note_contacts(details: dict, result: MotionResult) -> dict:
    """``details`` with the motion's peak contact force (N) and touched bodies folded in."""
    seen = list(details.get("contacts", ()))
    seen += [c for c in result.contacts if c not in seen]
    return {**details, "peak_force_n": max(float(details.get("peak_force_n", 0.0)), result.peak_force_n),
            "contacts": tuple(seen)}


def _fail_motion(stage: str, result: MotionResult, details: dict, collision_kind: str,
                 other_kind: str) -> GraspOutcome:
    details = {**details, "stage": stage, "motion": result.message, "collision": result.collision}
    kind = collision_kind if result.collision else other_kind
    return GraspOutcome(False, kind, details)


def execute_grasp(rig: Rig, grasp: Grasp, config: ExecuteConfig = ExecuteConfig()) -> GraspOutcome:
    """Run one grasp attempt with ``rig`` and report what happened.

    Args:
        rig: the devices (arm, gripper, ...) and ``T_world_base``.
        grasp: the grasp in the world frame (a camera-frame one: ``grasp.transformed(T_world_cam)``).
        config: speeds, distances, force, hold time.

    Returns:
        :class:`GraspOutcome` with kind ``success | unreachable | collision | empty | slipped``.
    """
    if not isinstance(grasp, Grasp):
        raise TypeError(f"execute_grasp needs a grasping.grasp_group.Grasp, got {type(grasp).__name__}")
    if config.guarded and not isinstance(rig.arm, GuardedMove):
        raise ValueError(f"ExecuteConfig.guarded_retry_m and guarded_approach_n need an arm with "
                         f"move_until_contact; {type(rig.arm).__name__} has none")
    if config.guarded_recenter_m is not None and not isinstance(rig.gripper, OneSidedContact):
        raise ValueError(f"ExecuteConfig.guarded_recenter_m needs a gripper that tells which finger touches "
                         f"(one_sided_contact); {type(rig.gripper).__name__} does not")
    width = grasp.width_m
    details = {"grasp_width_m": width, "T_world_tcp_goal": grasp.tcp_pose()}
    T_goal = tcp_goal(rig, grasp, config.pregrasp_m)
    if T_goal is None:
        return GraspOutcome(False, "unreachable", {**details, "stage": "plan"})
    T_base_world = np.linalg.inv(rig.T_world_base)
    T_pre = T_goal @ approach_offset(-config.pregrasp_m)
    _preshape(rig, width, config)
    res = rig.arm.move_linear(T_base_world @ T_pre, config.transit_speed_mps, config.accel_mps2)
    details = _note_contacts(details, res)
    if not res.completed:
        return _fail_motion("pregrasp", res, details, "collision", "unreachable")
    if config.guarded_approach_n is None:
        res = rig.arm.move_linear(T_base_world @ T_goal, config.approach_speed_mps, config.accel_mps2)
    else:
        res, T_goal, touch = _approach_guarded(rig, T_goal, config)
        details = {**details, "approach": res.message}
        if touch is not None:
            details["touch_world"] = touch
    details = _note_contacts(details, res)
    if not res.completed:
        return _fail_motion("approach", res, details, "collision", "unreachable")
    closed_width = rig.gripper.close(config.force_n, config.close_speed_mps)
    details = {**details, "closed_width_m": closed_width}
    empty = _closed_on_nothing(rig, closed_width, config)
    if empty and config.guarded_retry_m is not None:
        res, T_goal = _retry_deeper(rig, T_goal, width, config)
        details = _note_contacts({**details, "retry": res.message}, res)
        if not res.completed:
            return _fail_motion("retry", res, details, "collision", "unreachable")
        closed_width = rig.gripper.close(config.force_n, config.close_speed_mps)
        details = {**details, "closed_width_m": closed_width}
        empty = _closed_on_nothing(rig, closed_width, config)
    if empty:
        rig.gripper.open()
        return GraspOutcome(False, "empty", {**details, "stage": "close"})
    T_lift = T_goal.copy()
    T_lift[2, 3] += config.lift_m
    res = rig.arm.move_linear(T_base_world @ T_lift, config.approach_speed_mps, config.accel_mps2)
    details = _note_contacts(details, res)
    if res.collision:
        return _fail_motion("lift", res, details, "collision", "slipped")
    if not rig.gripper.is_holding():
        return GraspOutcome(False, "slipped", {**details, "stage": "lift", "motion": res.message,
                                               "final_width_m": rig.gripper.width()})
    _wait(rig, config.hold_s)
    return _final_outcome(rig, {**details, "lift_motion": res.message})


def _closed_on_nothing(rig: Rig, closed_width: float, config: ExecuteConfig) -> bool:
    return closed_width < config.min_width_m or not rig.gripper.is_holding()


def _retry_deeper(rig: Rig, T_goal: np.ndarray, width_m: float, config: ExecuteConfig):
    """Open, approach guarded up to ``guarded_retry_m`` past the world TCP goal ``T_goal``, back off;
    returns the last motion's result and the world TCP pose to close and lift from."""
    T_base_world = np.linalg.inv(rig.T_world_base)
    _preshape(rig, width_m, config)
    res = rig.arm.move_until_contact(T_base_world @ T_goal @ approach_offset(config.guarded_retry_m),
                                     config.approach_speed_mps, config.accel_mps2, config.guard_force_n)
    if not res.completed:
        return res, T_goal
    return _back_off_to(rig, res, T_goal @ approach_offset(max(0.0, _past(rig, T_goal) - config.guard_backoff_m)),
                        config)


def _approach_guarded(rig: Rig, T_goal: np.ndarray, config: ExecuteConfig):
    """Approach the world TCP goal ``T_goal`` as a guarded move (``guarded_approach_n``); stopped
    on a contact more than 1 mm short of it, back off. Returns the last motion's result, the world
    TCP pose to close and lift from, and where one finger alone was stopped (:func:`_touch_point`,
    else ``None``)."""
    res = rig.arm.move_until_contact(np.linalg.inv(rig.T_world_base) @ T_goal, config.approach_speed_mps,
                                     config.accel_mps2, config.guarded_approach_n)
    short = -_past(rig, T_goal)
    if not res.completed or short < 1e-3:
        return res, T_goal, None
    towards = rig.gripper.one_sided_contact() if isinstance(rig.gripper, OneSidedContact) else None
    touch = None if towards is None else _touch_point(rig, towards)
    if towards is not None and config.guarded_recenter_m is not None:
        return (*_recenter(rig, res, T_goal, towards, config), touch)
    return (*_back_off_to(rig, res, T_goal @ approach_offset(-short - config.guard_backoff_m), config), touch)


def _touch_point(rig: Rig, towards: np.ndarray) -> tuple:
    """Where the one finger that stopped the approach touches (world, metres, as a JSON-ready
    tuple): the pad tip of that finger, half the opening from the TCP (the open pad tips' centre)
    along ``towards``. A point the object's real surface passes through, whatever the depth said."""
    p = (rig.T_world_base @ rig.arm.tcp_pose())[:3, 3] + np.asarray(towards, dtype=np.float64) * rig.gripper.width() / 2
    return tuple(float(v) for v in p)


def _recenter(rig: Rig, first: MotionResult, T_goal: np.ndarray, towards: np.ndarray, config: ExecuteConfig):
    """The guarded approach to ``T_goal`` stopped on one finger: back up to the pre-grasp, move over
    ``guarded_recenter_m`` along ``towards`` (world, the closing axis from the free finger to the
    touching one) and approach the moved goal guarded once more, then back off as after any stop short.
    Returns the motions' result as one and the world TCP pose to close and lift from."""
    T_base_world = np.linalg.inv(rig.T_world_base)
    T_moved = T_goal.copy()
    T_moved[:3, 3] += config.guarded_recenter_m * towards
    results = [first]
    for T in (T_goal @ approach_offset(-config.pregrasp_m), T_moved @ approach_offset(-config.pregrasp_m)):
        results.append(rig.arm.move_linear(T_base_world @ T, config.approach_speed_mps, config.accel_mps2))
        if not results[-1].completed:
            return _merged(results), T_goal
    results.append(rig.arm.move_until_contact(T_base_world @ T_moved, config.approach_speed_mps,
                                              config.accel_mps2, config.guarded_approach_n))
    short = -_past(rig, T_moved)
    if not results[-1].completed or short < 1e-3:
        return _merged(results), T_moved
    res, T_close = _back_off_to(rig, results[-1], T_moved @ approach_offset(-short - config.guard_backoff_m), config)
    return _merged(results[:-1] + [res]), T_close


def _merged(results: list[MotionResult]) -> MotionResult:
    """Consecutive motions as one result: the last one's completion and collision (the motion that
    ended the sequence says how it ended), every message and contact, the peak force of all."""
    return MotionResult(results[-1].completed, results[-1].collision,
                        "; ".join(r.message for r in results if r.message),
                        max(r.peak_force_n for r in results), tuple(c for r in results for c in r.contacts))


def _past(rig: Rig, T_goal: np.ndarray) -> float:
    """How far (m) the TCP now is past the world TCP pose ``T_goal`` along its approach axis."""
    return float((rig.T_world_base @ rig.arm.tcp_pose())[:3, 3] @ T_goal[:3, 0] - T_goal[:3, 3] @ T_goal[:3, 0])


def _back_off_to(rig: Rig, res: MotionResult, T_close: np.ndarray, config: ExecuteConfig):
    """After the guarded move ``res``, move to the world TCP pose ``T_close``; the two motions' result
    as one, and ``T_close``."""
    back = rig.arm.move_linear(np.linalg.inv(rig.T_world_base) @ T_close, config.approach_speed_mps,
                               config.accel_mps2)
    return _merged([res, back]), T_close


def _final_outcome(rig: Rig, details: dict) -> GraspOutcome:
    width = rig.gripper.width()
    details = {**details, "stage": "hold", "final_width_m": width}
    holding = rig.gripper.is_holding()
    object_id = None
    if isinstance(rig.gripper, HeldObjectSensor):
        object_id = rig.gripper.held_object()
        holding = holding and object_id is not None
    if holding:
        return GraspOutcome(True, "success", details, object_id)
    return GraspOutcome(False, "slipped", details)


def place_at(rig: Rig, drop_xyz_world, config: ExecuteConfig = ExecuteConfig(),
             carry_z_m: float | None = None) -> MotionResult:
    """Carry a held object to the world position ``drop_xyz_world`` (3,) metres and let it go.

    The gripper keeps its orientation: straight up to the carry height (the drop height, or
    ``carry_z_m`` when higher: a glass hanging 20 cm below the fingers must clear the tallest
    object left on the table), straight across to above the drop point, then open. Returns the
    last motion's result; the gripper opens whatever happened (a drop point outside the workspace
    is where the paper's grasped objects leave the table).
    """
    drop = np.asarray(drop_xyz_world, dtype=np.float64)
    if drop.shape != (3,) or not np.all(np.isfinite(drop)):
        raise ValueError(f"drop_xyz_world must be 3 finite numbers (metres), got {drop_xyz_world!r}")
    if carry_z_m is not None:
        drop = np.array([drop[0], drop[1], max(drop[2], float(carry_z_m))])
    T_base_world = np.linalg.inv(rig.T_world_base)
    T_up = rig.T_world_base @ rig.arm.tcp_pose()
    res = MotionResult(True)
    if T_up[2, 3] < drop[2] - 1e-3:
        T_up[2, 3] = drop[2]
        res = rig.arm.move_linear(T_base_world @ T_up, config.transit_speed_mps, config.accel_mps2)
    if res.completed:
        T_drop = T_up.copy()
        T_drop[:3, 3] = drop
        res = rig.arm.move_linear(T_base_world @ T_drop, config.transit_speed_mps, config.accel_mps2)
    rig.gripper.open()
    return res
