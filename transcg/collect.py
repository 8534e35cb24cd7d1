"""Pose math of the paper's collection pipeline (Sec. III, docs/collection.md).

An object's pose in the camera frame comes from the tracker: ``T_cam_obj = T_cam_tracker ·
T_tracker_marker · T_marker_obj``. When tracking fails at viewpoint k, the pose is recovered from a
tracked viewpoint k0 with the camera poses of the calibrated robot trajectory:
``(T_cam_obj)_k = T_k · (T_k0)^-1 · (T_cam_obj)_k0`` where ``T_k = T_cam_k_base`` maps the robot
base frame (here: the frame of the ArUco markers on the table) to camera frame k.

Also here: the tracker–camera calibration from board poses (``A_i = X · B_i · Y``), the
marker–object offset from an annotated pose, pose errors that respect an object's symmetry about
its z axis, and the ground-truth depth combination of the real dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from transcg.geometry import check_shape, invert_pose, make_pose, rotation_angle_deg, vector_angles


def object_in_camera(T_cam_tracker: np.ndarray, T_tracker_marker: np.ndarray, T_marker_obj: np.ndarray) -> np.ndarray:
    """``T_cam_obj`` from the tracker's extrinsics, the tracked marker pose and the marker-to-object offset."""
    for name, T in (("T_cam_tracker", T_cam_tracker), ("T_tracker_marker", T_tracker_marker),
                    ("T_marker_obj", T_marker_obj)):
        check_shape(np.asarray(T), (4, 4), name)
    return np.asarray(T_cam_tracker) @ np.asarray(T_tracker_marker) @ np.asarray(T_marker_obj)


def recover_poses(T_cam_base: list[np.ndarray], T_cam_obj: list[np.ndarray | None]) -> list[np.ndarray]:
    """Fill the viewpoints whose tracking failed from the nearest tracked viewpoint.

    Args:
        T_cam_base: per viewpoint k, the 4×4 pose ``T_k`` of the robot base in camera frame k
            (from the calibrated trajectory).
        T_cam_obj: per viewpoint, the tracked 4×4 ``T_cam_obj`` or ``None`` where tracking failed.

    Returns:
        A pose for every viewpoint: tracked ones unchanged, failed ones
        ``T_k · (T_k0)^-1 · (T_cam_obj)_k0`` with k0 the nearest tracked viewpoint by index.

    Raises:
        ValueError: the lists differ in length, or no viewpoint was tracked.
    """
    if len(T_cam_base) != len(T_cam_obj):
        raise ValueError(f"{len(T_cam_base)} camera poses but {len(T_cam_obj)} object poses")
    tracked = [k for k, T in enumerate(T_cam_obj) if T is not None]
    if not tracked:
        raise ValueError("no viewpoint was tracked: the object's pose cannot be recovered")
    out = []
    for k, T in enumerate(T_cam_obj):
        if T is not None:
            out.append(np.asarray(T, dtype=np.float64))
            continue
        k0 = min(tracked, key=lambda j: abs(j - k))
        out.append(T_cam_base[k] @ invert_pose(T_cam_base[k0]) @ T_cam_obj[k0])
    return out


def marker_to_object(T_cam_tracker: np.ndarray, T_tracker_marker: np.ndarray, T_cam_obj: np.ndarray) -> np.ndarray:
    """``T_marker_obj`` from an annotated object pose ``T_cam_obj`` seen while the tracker reads the
    marker at ``T_tracker_marker`` (the inverse of :func:`object_in_camera`); all 4×4 float64."""
    return invert_pose(np.asarray(T_cam_tracker) @ np.asarray(T_tracker_marker)) @ np.asarray(T_cam_obj)


def pose_error(T_est: np.ndarray, T_true: np.ndarray, z_symmetry: int = 1) -> tuple[float, float]:
    """Translation error (mm) and rotation error (degrees) of a 4×4 pose estimate.

    Args:
        z_symmetry: the object's symmetry about its own z axis: 1 none, n >= 2 an n-fold symmetry
            (the error is the smallest over the n equivalent rotations), 0 a continuous one (a
            surface of revolution: only the direction of the z axis counts).
    """
    T_est, T_true = np.asarray(T_est, dtype=np.float64), np.asarray(T_true, dtype=np.float64)
    check_shape(T_est, (4, 4), "T_est")
    check_shape(T_true, (4, 4), "T_true")
    if z_symmetry < 0:
        raise ValueError(f"z_symmetry must be 0 (continuous), 1 (none) or n >= 2, got {z_symmetry}")
    mm = 1000.0 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    R_est, R_true = T_est[:3, :3], T_true[:3, :3]
    if z_symmetry == 0:
        return mm, float(np.degrees(vector_angles(R_est[:, 2], R_true[:, 2])))
    angles = []
    for k in range(z_symmetry):
        a = 2 * np.pi * k / z_symmetry
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        angles.append(rotation_angle_deg(R_est, R_true @ Rz))
    return mm, min(angles)


def _rotvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=np.float64))[0].ravel()


def pose_exp(x: np.ndarray) -> np.ndarray:
    """4×4 pose from a 6-vector (rotation vector in radians, translation in metres)."""
    return make_pose(cv2.Rodrigues(np.asarray(x[:3], dtype=np.float64))[0], x[3:6])


def pose_delta(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """6-vector (rotation vector rad, translation m) of ``T_a^-1 · T_b``: zero when they agree."""
    D = invert_pose(T_a) @ np.asarray(T_b)
    return np.concatenate([_rotvec(D[:3, :3]), D[:3, 3]])


@dataclass(frozen=True)
class TrackerCalibration:
    """The tracker–camera calibration of one camera.

    Attributes:
        T_cam_tracker: 4×4 pose of the tracker in the camera frame.
        T_marker_board: 4×4 pose of the board's ArUco frame in the frame of its tracker markers.
        residual_mm, residual_deg: per board pose, the disagreement between the board pose the
            camera saw and the one the tracker and the calibration predict (N,), mm and degrees.
    """

    T_cam_tracker: np.ndarray
    T_marker_board: np.ndarray
    residual_mm: np.ndarray
    residual_deg: np.ndarray

    def summary(self) -> dict:
        """Median and largest residuals (mm, degrees) and the number of board poses."""
        return {"board_poses": int(len(self.residual_mm)),
                "residual_mm_median": float(np.median(self.residual_mm)),
                "residual_mm_max": float(np.max(self.residual_mm)),
                "residual_deg_median": float(np.median(self.residual_deg)),
                "residual_deg_max": float(np.max(self.residual_deg))}


def calibrate_tracker_camera(T_cam_board: list, T_tracker_marker: list, sigma_m: float = 1e-3,
                             sigma_rad: float = np.radians(0.2)) -> TrackerCalibration:
    """Estimate ``T_cam_tracker`` from board poses seen by the camera (ArUco) and the tracker.

    Each board pose i gives ``T_cam_board_i = X · T_tracker_marker_i · Y`` with the unknowns
    ``X = T_cam_tracker`` and ``Y = T_marker_board`` (where the ArUco frame sits on the board's
    tracker markers): the robot–world/hand–eye problem ``A X = Z B``. OpenCV's
    ``calibrateRobotWorldHandEye`` (Shah's closed form) gives the start; a least-squares fit
    over all poses (residuals scaled by ``sigma_m`` and ``sigma_rad``) refines both.

    Args:
        T_cam_board: N 4×4 board poses in the camera frame (from the ArUco markers), N >= 3.
        T_tracker_marker: N 4×4 poses of the board's tracker markers in the tracker frame.

    Raises:
        ValueError: fewer than 3 poses, different counts, or wrong shapes.
    """
    from scipy.optimize import least_squares

    if len(T_cam_board) != len(T_tracker_marker):
        raise ValueError(f"{len(T_cam_board)} camera board poses but {len(T_tracker_marker)} tracker poses")
    if len(T_cam_board) < 3:
        raise ValueError(f"tracker-camera calibration needs >= 3 board poses with distinct rotations, "
                         f"got {len(T_cam_board)}")
    A = [np.asarray(T, dtype=np.float64) for T in T_cam_board]
    B = [np.asarray(T, dtype=np.float64) for T in T_tracker_marker]
    for i, (a, b) in enumerate(zip(A, B)):
        check_shape(a, (4, 4), f"T_cam_board[{i}]")
        check_shape(b, (4, 4), f"T_tracker_marker[{i}]")
    # OpenCV solves A_i X' = Z' B'_i with A_i = T_cam_board_i (world = board) and
    # B'_i = T_base_gripper-style inputs; ours is A_i Y^-1 = X B_i: X' = Y^-1, Z' = X, B'_i = B_i.
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        [a[:3, :3] for a in A], [a[:3, 3:4] for a in A], [b[:3, :3] for b in B], [b[:3, 3:4] for b in B])
    X0 = make_pose(R_g2c, np.ravel(t_g2c))
    Y0 = invert_pose(make_pose(R_b2w, np.ravel(t_b2w)))
    scale = np.array([sigma_rad] * 3 + [sigma_m] * 3)

    def residuals(x):
        X, Y = X0 @ pose_exp(x[:6]), Y0 @ pose_exp(x[6:])
        return np.concatenate([pose_delta(a, X @ b @ Y) / scale for a, b in zip(A, B)])

    fit = least_squares(residuals, np.zeros(12), method="lm")
    X, Y = X0 @ pose_exp(fit.x[:6]), Y0 @ pose_exp(fit.x[6:])
    errs = np.array([pose_error(X @ b @ Y, a) for a, b in zip(A, B)])
    return TrackerCalibration(X, Y, errs[:, 0], errs[:, 1])


def combine_gt_depth(object_depth_m: np.ndarray, raw_depth_m: np.ndarray,
                     occlusion_margin_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The real dataset's ground-truth depth and mask from rendered objects and raw depth.

    The rendered objects lie in front of the background the raw sensor sees correctly, so the
    ground truth is the per-pixel minimum of the two (docs/architecture.md#dataset-layout). A raw reading in front of
    a rendered object counts only when it is nearer by more than ``occlusion_margin_m`` (an opaque
    object in front), so the sensor's noise on the glass itself does not win; 0 gives the plain
    minimum.

    Args:
        object_depth_m: H×W float z-depth of the rendered objects, 0 where none.
        raw_depth_m: H×W float raw sensor depth, 0 where the sensor has none.

    Returns:
        ``(depth_gt_m, mask)``: H×W float32 metres (0 where neither has depth) and the bool mask of
        the pixels where a rendered object is visible.
    """
    obj, raw = np.asarray(object_depth_m, dtype=np.float32), np.asarray(raw_depth_m, dtype=np.float32)
    check_shape(obj, (None, None), "object_depth_m")
    check_shape(raw, obj.shape, "raw_depth_m")
    if occlusion_margin_m < 0:
        raise ValueError(f"occlusion_margin_m must be >= 0, got {occlusion_margin_m}")
    occluded = (raw > 0) & (raw < obj - occlusion_margin_m)
    mask = (obj > 0) & ~occluded
    return np.where(mask, obj, raw).astype(np.float32), mask
