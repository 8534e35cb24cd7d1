"""The robot model shared by the simulated and the real backend: UR arm kinematics, limits, 2F-85.

One home for every number and formula that describes the arm and the gripper, low enough in the
layering (``grasping``, numpy only) that ``sim`` and ``envs.real`` both import it:

- **Arm**: the published Denavit–Hartenberg parameters of Universal Robots arms (``UR_DH``), the
  forward kinematics ``T_base_flange(q)`` and the closed-form inverse kinematics (Hawkins 2013,
  "Analytic Inverse Kinematics for the Universal Robots UR-5/UR-10 Arms"), the joint limits and the
  hard speed/acceleration ceilings every backend enforces.
- **Gripper**: the Robotiq 2F-85 stroke and its datasheet force/speed ranges, and the grasp
  parameters of the GraspNet convention (finger height, approach-depth bins).

Frames (docs/architecture.md#frames-and-units): ``base`` is the UR controller's base frame (URDF
link ``base``, DH frame 0: z up, x pointing away from the cable side, i.e. the URDF ``base_link``
rotated by π about z); ``flange`` is the URDF's ``tool0`` (DH frame 6: z out of the flange).
The closed form gives up to 8 solutions; each joint may also be shifted by ±2π inside its limits,
and :func:`solve_ik` returns the one nearest the current joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# --- arm -----------------------------------------------------------------------------------------

#: Published DH parameters of Universal Robots arms: model -> (d, a), 6 values each, metres.
UR_DH = {
    "ur3e": ((0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921),
             (0.0, -0.24355, -0.2132, 0.0, 0.0, 0.0)),
    "ur5e": ((0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
             (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)),
    "ur10e": ((0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
              (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)),
    "ur5": ((0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823),
            (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)),
}
#: DH link twists (radians), the same for every UR model.
UR_DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

#: Joint limits (radians): the UR hardware range (±2π) with the elbow kept within ±π against
#: self-collision; the airo-models UR5e URDF that the simulator loads has the same limits.
UR_JOINT_MIN_RAD = (-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi)
UR_JOINT_MAX_RAD = tuple(-v for v in UR_JOINT_MIN_RAD)

#: Hard ceilings of the arm's motions: the simulated arm refuses anything faster, and a real
#: backend config above them is refused as a likely typo.
MAX_TCP_SPEED_MPS = 1.0
MAX_TCP_ACCEL_MPS2 = 3.0
MAX_JOINT_SPEED_RPS = np.pi
MAX_JOINT_ACCEL_RPS2 = 2 * np.pi

#: Axes of the project's TCP (the GraspNet grasp frame: x approach, y closing) in the flange's
#: (UR ``tool0``, z out of the flange): x_tcp = +z_flange, y_tcp = +y_flange, z_tcp = -x_flange.
#: The simulated 2F-85 is mounted so, and the real backend's default ``R_urtcp_tcp`` is the same.
R_FLANGE_TCP = ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))

# --- gripper (Robotiq 2F-85) and the GraspNet grasp parameters ------------------------------------

#: Finger opening of the 2F-85 when fully open, metres (85 mm stroke).
GRIPPER_STROKE_M = 0.085
#: How far the 2F-85's pad tips move forward along the approach as the fingers close, metres.
PAD_TIP_ADVANCE_M = 0.014
#: 2F-85 datasheet ranges of the grip force and the finger speed.
GRIP_FORCE_RANGE_N = (20.0, 235.0)
GRIP_SPEED_RANGE_MPS = (0.02, 0.15)
#: Finger height of a GraspNet grasp (graspnetAPI's ``height``), metres.
GRASP_HEIGHT_M = 0.02
#: GraspNet-baseline's approach-depth bins, metres: how far the fingertips go past the grasp point.
GRASP_DEPTHS_M = (0.01, 0.02, 0.03, 0.04)


@dataclass(frozen=True)
class IKSolution:
    """Result of :func:`solve_ik`.

    Attributes:
        q: (6,) joint angles in radians, or ``None`` when unreachable.
        reason: why no solution was found ("" when ``q`` is set).
    """

    q: np.ndarray | None
    reason: str = ""

    @property
    def reachable(self) -> bool:
        return self.q is not None


def _dh_params(model: str) -> tuple[np.ndarray, np.ndarray]:
    if model not in UR_DH:
        raise ValueError(f"unknown UR model {model!r}; expected one of {sorted(UR_DH)}")
    d, a = UR_DH[model]
    return np.asarray(d), np.asarray(a)


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array((ct, -st * ca, st * sa, a * ct,
                     st, ct * ca, -ct * sa, a * st,
                     0.0, sa, ca, d,
                     0.0, 0.0, 0.0, 1.0)).reshape(4, 4)  # a flat tuple: faster than nested lists


def forward_kinematics(q: np.ndarray, model: str = "ur5e") -> np.ndarray:
    """Forward kinematics of a UR arm: ``T_base_flange``.

    Args:
        q: (6,) joint angles in radians (base, shoulder, elbow, wrist 1, 2, 3).
        model: a key of ``UR_DH``.

    Returns:
        4×4 ``float64`` pose of the flange (``tool0``) in the controller's base frame. The nominal
        parameters agree with a factory-calibrated arm to a few millimetres.
    """
    q = _check_q(q)
    d, a = _dh_params(model)
    T = np.eye(4)
    for i in range(6):
        T = T @ _dh(q[i], d[i], a[i], UR_DH_ALPHA[i])
    return T


def ik_solutions(T_base_flange: np.ndarray, model: str = "ur5e") -> np.ndarray:
    """All closed-form IK solutions of ``T_base_flange`` (4×4): (k, 6) radians in (-π, π], k <= 8.

    k = 0 when the pose is out of reach.
    """
    T = np.asarray(T_base_flange, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_base_flange must be 4x4, got {T.shape}")
    return ik_solutions_many(T[None], model)[0]


def ik_solutions_many(T_base_flange: np.ndarray, model: str = "ur5e") -> list[np.ndarray]:
    """:func:`ik_solutions` of each of (n, 4, 4) poses: n arrays (k_i, 6), in one pass of array
    arithmetic over the poses (a Cartesian move's waypoints: 6x faster than one call per pose; a
    single pose takes about 1.2 ms, against 0.4 ms for the scalar closed form it replaced).

    The values are :func:`ik_solutions`' bit for bit: every step is an elementwise ufunc or a
    stacked 4x4 matmul (one BLAS product per pose), except the square of ``|p13|``, which is taken
    per pose as a scalar power (numpy squares arrays by multiplication, scalars by ``pow``: they
    differ in the last bit about once in a thousand).
    """
    T = np.asarray(T_base_flange, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_base_flange must be (n, 4, 4), got {T.shape}")
    d, a = _dh_params(model)
    d1, _, _, d4, d5, d6 = d
    a2, a3 = a[1], a[2]
    p05 = T @ np.array([0.0, 0.0, -d6, 1.0])
    r = np.hypot(p05[:, 0], p05[:, 1])
    reach = r >= abs(d4) + 1e-9
    sols, oks = [], []  # the eight branches in the order (s1, s5, s3) of the closed form
    with np.errstate(invalid="ignore", divide="ignore"):  # out-of-reach branches: NaN, masked out
        for s1 in (1.0, -1.0):
            th1 = np.arctan2(p05[:, 1], p05[:, 0]) + s1 * np.arccos(d4 / r) + np.pi / 2
            c5 = (T[:, 0, 3] * np.sin(th1) - T[:, 1, 3] * np.cos(th1) - d4) / d6
            ok5 = reach & (np.abs(c5) <= 1.0 + 1e-9)
            T10_T = _invert_poses(_dh_many(th1, d1, 0.0, UR_DH_ALPHA[0])) @ T  # both th5 branches share it
            for s5 in (1.0, -1.0):
                th5 = s5 * np.arccos(np.clip(c5, -1.0, 1.0))
                for q, ok in _wrist_and_arm(T, T10_T, th1, th5, a2, a3, d4, d5, d6):
                    sols.append(q)
                    oks.append(ok & ok5)
    q, ok = _wrap(np.stack(sols, axis=1)), np.stack(oks, axis=1)  # (n, 8, 6), (n, 8)
    return [qi[oki] for qi, oki in zip(q, ok)]


def _wrist_and_arm(T, T10_T, th1, th5, a2, a3, d4, d5, d6):
    """The two (elbow up/down) solutions (n, 6) and their validity (n,) of the branches (th1, th5);
    ``T10_T`` is ``inv(T01(th1)) @ T``."""
    s5 = np.sin(th5)
    # R_60 = R^T: its entries [1,0], [1,1], [0,0], [0,1] are T's [0,1], [1,1], [0,0], [1,0];
    # at a wrist singularity theta6 is free: 0, and the caller's nearest choice fixes it
    th6 = np.where(np.abs(s5) < 1e-9, 0.0,
                   np.arctan2((-T[:, 0, 1] * np.sin(th1) + T[:, 1, 1] * np.cos(th1)) / s5,
                              (T[:, 0, 0] * np.sin(th1) - T[:, 1, 0] * np.cos(th1)) / s5))
    T45 = _dh_many(th5, d5, 0.0, UR_DH_ALPHA[4])
    T56 = _dh_many(th6, d6, 0.0, UR_DH_ALPHA[5])
    T14 = T10_T @ _invert_poses(T45 @ T56)
    p13 = T14 @ np.array([0.0, -d4, 0.0, 1.0]) - np.array([0.0, 0.0, 0.0, 1.0])
    n13 = np.array([np.linalg.norm(p[:3]) for p in p13])  # per pose: a 1-D norm is a BLAS dot
    c3 = (np.array([v ** 2 for v in n13]) - a2 ** 2 - a3 ** 2) / (2 * a2 * a3)
    ok = np.abs(c3) <= 1.0 + 1e-9
    for s3 in (1.0, -1.0):
        th3 = s3 * np.arccos(np.clip(c3, -1.0, 1.0))
        th2 = -np.arctan2(p13[:, 1], -p13[:, 0]) + np.arcsin(np.clip(a3 * np.sin(th3) / n13, -1.0, 1.0))
        T34 = _invert_poses(_dh_many(th2, 0.0, a2, 0.0) @ _dh_many(th3, 0.0, a3, 0.0)) @ T14
        th4 = np.arctan2(T34[:, 1, 0], T34[:, 0, 0])
        yield np.stack([th1, th2, th3, th4, th5, th6], axis=-1), ok


def _dh_many(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """:func:`_dh` of each angle of ``theta`` (n,): (n, 4, 4), its entries assigned in place (a
    solve builds 26 of these: stacking 16 columns each cost more than the arithmetic)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    out = np.zeros((len(ct), 4, 4))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2], out[:, 0, 3] = ct, -st * ca, st * sa, a * ct
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2], out[:, 1, 3] = st, ct * ca, -ct * sa, a * st
    out[:, 2, 1], out[:, 2, 2], out[:, 2, 3], out[:, 3, 3] = sa, ca, d, 1.0
    return out


def _invert_poses(T: np.ndarray) -> np.ndarray:
    """:func:`transcg.geometry.invert_pose` of each of (n, 4, 4) rigid poses, its values bit for bit:
    the translation is its expression per pose, on views of the same layout, so that numpy takes the
    same product (BLAS or its own loop, which may round differently) on every CPU."""
    out = np.zeros_like(T)
    out[:, :3, :3] = T[:, :3, :3].transpose(0, 2, 1)
    out[:, :3, 3] = [-R.T @ t for R, t in zip(T[:, :3, :3], T[:, :3, 3])]
    out[:, 3, 3] = 1.0
    return out


def solve_ik(T_base_flange: np.ndarray, q_current: np.ndarray, lower=UR_JOINT_MIN_RAD,
             upper=UR_JOINT_MAX_RAD, tol_m: float = 1e-5, model: str = "ur5e") -> IKSolution:
    """The IK solution of ``T_base_flange`` (4×4) nearest ``q_current`` (6,) within ``[lower, upper]``.

    Each closed-form solution is also tried with every joint shifted by ±2π; the candidate with
    the smallest max-abs joint change wins. Solutions whose FK misses the target by more than
    ``tol_m`` metres (numerical trouble at singularities) are dropped.

    Returns:
        :class:`IKSolution` with ``q`` (6,) radians, or ``q=None`` and the reason.
    """
    return nearest_ik_solution(ik_solutions(T_base_flange, model), T_base_flange, q_current, lower, upper,
                               tol_m, model)


def nearest_ik_solution(solutions: np.ndarray, T_base_flange: np.ndarray, q_current: np.ndarray,
                        lower=UR_JOINT_MIN_RAD, upper=UR_JOINT_MAX_RAD, tol_m: float = 1e-5,
                        model: str = "ur5e") -> IKSolution:
    """:func:`solve_ik`'s choice among ``solutions`` (k, 6), the closed-form solutions of
    ``T_base_flange`` (:func:`ik_solutions`, or one pose's of :func:`ik_solutions_many`)."""
    q_current = _check_q(q_current)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    base = np.array(solutions, dtype=np.float64)  # a copy: the singular wrist's joint is set below
    if len(base) == 0:
        return IKSolution(None, "pose out of the arm's reach")
    singular = np.abs(np.sin(base[:, 4])) < 1e-9
    base[singular, 5] = q_current[5]  # keep the free joint at a singular wrist
    shifts = base[:, None, :] + _SHIFTS[None, :, None]  # (k, 5, 6)
    ok = (shifts >= lower - 1e-9) & (shifts <= upper + 1e-9)
    dist = np.where(ok, np.abs(shifts - q_current), np.inf)
    pick = np.argmin(dist, axis=1)  # (k, 6) nearest allowed shift per joint
    cand = np.take_along_axis(shifts, pick[:, None, :], axis=1)[:, 0, :]
    cand_dist = np.take_along_axis(dist, pick[:, None, :], axis=1)[:, 0, :]
    cost = cand_dist.max(axis=1) + 1e-3 * cand_dist.sum(axis=1)
    for i in np.argsort(cost):
        if not np.isfinite(cost[i]):
            break
        if _fk_matches(cand[i], T_base_flange, tol_m, model):
            return IKSolution(cand[i].copy())
    return IKSolution(None, "no solution within the joint limits")


_SHIFTS = 2 * np.pi * np.arange(-2, 3, dtype=np.float64)


def _fk_matches(q, T_target, tol_m, model):
    T = forward_kinematics(q, model)
    return (np.linalg.norm(T[:3, 3] - T_target[:3, 3]) < tol_m
            and np.linalg.norm(T[:3, :3] - T_target[:3, :3]) < 1e-4)


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + np.pi) % (2 * np.pi) - np.pi


def _check_q(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ValueError(f"joint vector must be 6 finite radians, got shape {q.shape}")
    return q


__all__ = ["UR_DH", "UR_DH_ALPHA", "UR_JOINT_MIN_RAD", "UR_JOINT_MAX_RAD", "MAX_TCP_SPEED_MPS",
           "MAX_TCP_ACCEL_MPS2", "MAX_JOINT_SPEED_RPS", "MAX_JOINT_ACCEL_RPS2", "R_FLANGE_TCP", "GRIPPER_STROKE_M",
           "GRIP_FORCE_RANGE_N", "GRIP_SPEED_RANGE_MPS", "GRASP_HEIGHT_M", "GRASP_DEPTHS_M",
           "IKSolution", "forward_kinematics", "ik_solutions", "ik_solutions_many", "nearest_ik_solution",
           "solve_ik"]
