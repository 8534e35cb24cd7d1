"""Time-scaled joint and Cartesian trajectories with speed and acceleration limits.

Both use a trapezoidal velocity profile ``s(t)`` in [0, 1] along a straight path (joint space or
TCP position + slerped orientation). A Cartesian path is turned into joint waypoints with the
analytic IK, each solution nearest the previous one; a jump larger than the joint speed limit
allows (a singularity or an IK branch switch) is reported as a failure, not executed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasping.robot_model import (UR_JOINT_MAX_RAD, UR_JOINT_MIN_RAD, ik_solutions_many, nearest_ik_solution,
                                  solve_ik)
from transcg.geometry import rotation_angle_deg


@dataclass(frozen=True)
class TrapezoidProfile:
    """Trapezoidal time scaling of a path of length ``distance`` with caps ``vmax``, ``amax``."""

    distance: float
    vmax: float
    amax: float

    def __post_init__(self) -> None:
        if self.distance < 0 or self.vmax <= 0 or self.amax <= 0:
            raise ValueError(f"need distance >= 0, vmax > 0, amax > 0; got {self.distance}, "
                             f"{self.vmax}, {self.amax}")

    @property
    def _ramp(self) -> tuple[float, float]:
        t_acc = self.vmax / self.amax
        if self.amax * t_acc ** 2 >= self.distance:  # triangle: never reaches vmax
            t_acc = np.sqrt(self.distance / self.amax)
            return t_acc, 0.0
        return t_acc, (self.distance - self.amax * t_acc ** 2) / self.vmax

    @property
    def duration(self) -> float:
        t_acc, t_flat = self._ramp
        return 2 * t_acc + t_flat

    def s(self, t: float) -> float:
        """Fraction of the path covered at time ``t`` seconds (0..1)."""
        if self.distance == 0:
            return 1.0
        t_acc, t_flat = self._ramp
        v_peak = self.amax * t_acc
        t = float(np.clip(t, 0.0, 2 * t_acc + t_flat))
        if t < t_acc:
            d = 0.5 * self.amax * t ** 2
        elif t < t_acc + t_flat:
            d = 0.5 * v_peak * t_acc + v_peak * (t - t_acc)
        else:
            tr = 2 * t_acc + t_flat - t
            d = self.distance - 0.5 * self.amax * tr ** 2
        return d / self.distance


@dataclass(frozen=True)
class JointTrajectory:
    """Straight joint-space motion from ``q0`` to ``q1`` (radians), synchronised on all joints."""

    q0: np.ndarray
    q1: np.ndarray
    profile: TrapezoidProfile

    @property
    def duration(self) -> float:
        return self.profile.duration

    def sample(self, t: float) -> np.ndarray:
        """Joint angles (6,) at time ``t`` seconds."""
        return self.q0 + self.profile.s(t) * (self.q1 - self.q0)


def plan_joint(q0: np.ndarray, q1: np.ndarray, speed_rps: float, accel_rps2: float) -> JointTrajectory:
    """Joint trajectory whose fastest joint respects ``speed_rps`` and ``accel_rps2``."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    if q0.shape != (6,) or q1.shape != (6,):
        raise ValueError(f"q0 and q1 must have shape (6,), got {q0.shape}, {q1.shape}")
    if np.any(q1 < UR_JOINT_MIN_RAD) or np.any(q1 > UR_JOINT_MAX_RAD):
        raise ValueError(f"target joints {np.round(q1, 3)} outside the limits "
                         f"[{np.round(UR_JOINT_MIN_RAD, 3)}, {np.round(UR_JOINT_MAX_RAD, 3)}]")
    dist = float(np.max(np.abs(q1 - q0)))
    return JointTrajectory(q0.copy(), q1.copy(), TrapezoidProfile(dist, speed_rps, accel_rps2))


@dataclass(frozen=True)
class CartesianTrajectory:
    """Straight-line TCP motion (position lerp + orientation slerp) with one time scaling."""

    T0: np.ndarray
    T1: np.ndarray
    profile: TrapezoidProfile
    rot_per_m: float  # radians of rotation per metre of path-equivalent length

    @property
    def duration(self) -> float:
        return self.profile.duration

    def sample(self, t: float) -> np.ndarray:
        """4x4 pose at time ``t`` seconds."""
        return self.sample_many(np.array([t], dtype=np.float64))[0]

    def sample_many(self, times: np.ndarray) -> np.ndarray:
        """(k, 4, 4) poses at the times ``times`` (k,) seconds: one slerp for all of them, the same
        values as :meth:`sample` at each time (scipy's rotations are computed element by element)."""
        from scipy.spatial.transform import Rotation, Slerp

        s = np.array([self.profile.s(float(t)) for t in np.asarray(times, dtype=np.float64).reshape(-1)])
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([self.T0[:3, :3], self.T1[:3, :3]])))
        T = np.broadcast_to(np.eye(4), (len(s), 4, 4)).copy()
        T[:, :3, :3] = slerp(s).as_matrix()
        T[:, :3, 3] = (1 - s)[:, None] * self.T0[:3, 3] + s[:, None] * self.T1[:3, 3]
        return T


def plan_linear(T0: np.ndarray, T1: np.ndarray, speed_mps: float, accel_mps2: float,
                rot_speed_rps: float = 1.0) -> CartesianTrajectory:
    """Cartesian trajectory; the rotation is scaled so it also respects ``rot_speed_rps``."""
    T0 = np.asarray(T0, dtype=np.float64)
    T1 = np.asarray(T1, dtype=np.float64)
    if T0.shape != (4, 4) or T1.shape != (4, 4):
        raise ValueError(f"T0 and T1 must be 4x4, got {T0.shape}, {T1.shape}")
    trans = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    angle = float(np.deg2rad(rotation_angle_deg(T0[:3, :3], T1[:3, :3])))
    length = max(trans, angle * speed_mps / rot_speed_rps)
    return CartesianTrajectory(T0.copy(), T1.copy(), TrapezoidProfile(length, speed_mps, accel_mps2),
                               angle / length if length > 0 else 0.0)


def cartesian_to_joints(traj: CartesianTrajectory, q_start: np.ndarray, T_flange_tcp: np.ndarray,
                        dt_s: float, max_joint_speed_rps: float = np.pi):
    """Joint waypoints (k, 6) every ``dt_s`` along ``traj`` (poses ``T_base_tcp``).

    Returns:
        ``(times (k,), q (k, 6), reason)``; ``reason`` is "" on success, otherwise the arrays are
        truncated at the first waypoint that is unreachable or needs a joint jump faster than
        ``max_joint_speed_rps``.
    """
    T_tcp_flange = np.linalg.inv(T_flange_tcp)
    n = max(1, int(np.ceil(traj.duration / dt_s)))
    times = np.linspace(0.0, traj.duration, n + 1)
    qs = [np.asarray(q_start, dtype=np.float64)]
    goal = solve_ik(traj.T1 @ T_tcp_flange, qs[0])
    if not goal.reachable:
        return times[:1], np.array(qs), f"goal unreachable: {goal.reason}"
    dt = max(times[1] - times[0], 1e-12)  # a zero-length move has one zero-length step
    flanges = traj.sample_many(times[1:]) @ T_tcp_flange  # (n, 4, 4): all waypoints in one slerp
    for t, T_base_flange, solutions in zip(times[1:], flanges, ik_solutions_many(flanges)):
        sol = nearest_ik_solution(solutions, T_base_flange, qs[-1])
        if not sol.reachable:
            return times[: len(qs)], np.array(qs), f"unreachable at t={t:.3f}s: {sol.reason}"
        step = np.max(np.abs(sol.q - qs[-1])) / dt
        if step > max_joint_speed_rps:
            return times[: len(qs)], np.array(qs), (f"joint speed {step:.2f} rad/s needed at "
                                                    f"t={t:.3f}s (singularity or branch switch)")
        qs.append(sol.q)
    return times, np.array(qs), ""


def interpolate_waypoints(times: np.ndarray, qs: np.ndarray, t) -> np.ndarray:
    """Joint angles by linear interpolation of waypoints ``qs`` (k, 6) at ``times`` (k,) seconds:
    (6,) at a scalar ``t``, (n, 6) at an array ``t`` (n,) (one ``np.interp`` per joint for all
    times: the same values as one call per time)."""
    return np.stack([np.interp(t, times, qs[:, j]) for j in range(qs.shape[1])], axis=-1)
