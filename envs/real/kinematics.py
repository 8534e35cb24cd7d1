"""Pose conversions and checks used by the real arm driver and its safety checks.

``ur_rtde`` speaks poses as ``[x, y, z, rx, ry, rz]``: a translation in metres and an axis-angle
rotation vector in radians, in the robot's ``base`` frame (the controller's base, which is the ROS
``base`` link, not ``base_link``: they differ by 180° about z). The project speaks 4×4 ``float64``
poses; this module converts between the two. The arm's kinematics (DH table, forward and inverse
kinematics, joint limits) are the robot model shared with the simulator, ``grasping.robot_model``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from transcg.geometry import rotation_angles


def check_rigid(T: np.ndarray, name: str, tol: float = 1e-5) -> np.ndarray:
    """Validate a 4×4 rigid transform and return it as ``float64``.

    Raises:
        ValueError: naming ``name`` if the shape is not 4×4, values are not finite, the last row is
            not ``[0, 0, 0, 1]`` or the rotation is not orthonormal with determinant +1 within ``tol``.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4×4 pose, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite, got {T.tolist()}")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise ValueError(f"{name} must have last row [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if ortho > tol or abs(det - 1.0) > tol:
        raise ValueError(
            f"{name} must hold a rotation (orthonormal, det +1 within {tol:g}); "
            f"got max|RᵀR − I| = {ortho:.3g}, det = {det:.6f}"
        )
    return T


def pose_to_vector(T: np.ndarray) -> list[float]:
    """4×4 pose -> ``[x, y, z, rx, ry, rz]`` (metres, axis-angle radians) as ur_rtde expects."""
    T = check_rigid(T, "pose")
    rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return [float(v) for v in (*T[:3, 3], *rotvec)]


def vector_to_pose(vec) -> np.ndarray:
    """``[x, y, z, rx, ry, rz]`` (metres, axis-angle radians) -> 4×4 ``float64`` pose."""
    vec = np.asarray(vec, dtype=np.float64)
    if vec.shape != (6,) or not np.all(np.isfinite(vec)):
        raise ValueError(f"a UR pose vector must be 6 finite numbers [x,y,z,rx,ry,rz], got {vec.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(vec[3:]).as_matrix()
    T[:3, 3] = vec[:3]
    return T


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (metres) and rotation (radians) between two 4×4 poses."""
    dt = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    return dt, float(rotation_angles(T_a[:3, :3], T_b[:3, :3]))
