"""Camera and pose geometry shared by every package.

Conventions (docs/architecture.md#frames-and-units): metres; OpenCV camera frame (x right, y down, z forward); depth is z
along the optical axis with 0 meaning "no measurement"; poses are 4×4 float64 matrices where
``T_a_b`` maps points in frame b to frame a.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Full-resolution size of both TransCG colour cameras, (width, height) in pixels.
TRANSCG_IMAGE_SIZE = (1280, 720)


@dataclass(frozen=True)
class CameraModel:
    """A pinhole colour camera of the TransCG rig.

    Attributes:
        name: ``"D435"`` or ``"L515"``.
        index: the dataset's camera number ``c`` in ``rgb{c}.png`` (1 = D435, 2 = L515).
        fx, fy, cx, cy: intrinsics in pixels at ``width`` × ``height``.
        depth_scale: the uint16 depth-PNG units per metre (D435 1000, L515 4000).
    """

    name: str
    index: int
    fx: float
    fy: float
    cx: float
    cy: float
    width: int = TRANSCG_IMAGE_SIZE[0]
    height: int = TRANSCG_IMAGE_SIZE[1]
    depth_scale: float = 1000.0

    @property
    def K(self) -> np.ndarray:
        """The 3×3 float64 intrinsic matrix at the camera's native resolution."""
        return intrinsic_matrix(self.fx, self.fy, self.cx, self.cy)

    def scaled_K(self, width: int, height: int) -> np.ndarray:
        """The 3×3 intrinsic matrix for the image resized to ``width`` × ``height`` pixels."""
        return scale_intrinsics(self.K, (self.width, self.height), (width, height))


D435 = CameraModel("D435", 1, 927.17, 927.37, 651.32, 349.62, depth_scale=1000.0)
L515 = CameraModel("L515", 2, 902.403, 902.803, 650.961, 365.441, depth_scale=4000.0)
CAMERAS = {1: D435, 2: L515}
CAMERAS_BY_NAME = {"d435": D435, "l515": L515}


def camera_by_name(name: str) -> CameraModel:
    """Look a TransCG camera up by name (``"d435"`` or ``"l515"``, any case)."""
    try:
        return CAMERAS_BY_NAME[name.lower()]
    except KeyError:
        raise ValueError(f"unknown camera {name!r}; expected one of {sorted(CAMERAS_BY_NAME)}") from None


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Build a 3×3 float64 pinhole intrinsic matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Rescale intrinsics for an image resized from ``from_size`` to ``to_size`` (width, height).

    Uses the pixel-edge convention of ``cv2.resize``: a pixel centre u maps to
    (u + 0.5)·s − 0.5, so the principal point shifts by half a pixel as well as scaling.
    """
    K = np.asarray(K, dtype=np.float64)
    check_shape(K, (3, 3), "K")
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    out = K.copy()
    out[0, 0] *= sx
    out[1, 1] *= sy
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def check_shape(array: np.ndarray, shape: tuple, name: str) -> None:
    """Raise ``ValueError`` unless ``array.shape`` matches ``shape`` (``None`` matches any size)."""
    ok = array.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, array.shape))
    if not ok:
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{name} must have shape {want}, got {tuple(array.shape)}")


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project a depth map to camera-frame points.

    Args:
        depth_m: H×W depth in metres (z along the optical axis; 0 = no measurement).
        K: 3×3 intrinsics for this image size.

    Returns:
        H×W×3 float32 points in the camera frame (metres); invalid pixels give (0, 0, 0).
    """
    depth_m = np.asarray(depth_m)
    check_shape(depth_m, (None, None), "depth_m")
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = depth_m.astype(np.float32)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1).astype(np.float32)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project N×3 camera-frame points to N×2 pixel coordinates (u, v)."""
    points_cam = np.asarray(points_cam, dtype=np.float64)
    check_shape(points_cam, (None, 3), "points_cam")
    z = points_cam[:, 2:3]
    uv = points_cam[:, :2] / z
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map N×3 points from frame b to frame a with the 4×4 pose ``T_a_b``."""
    points_b = np.asarray(points_b)
    check_shape(points_b, (None, 3), "points_b")
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_pose(T_a_b: np.ndarray) -> np.ndarray:
    """Invert a rigid 4×4 pose: returns ``T_b_a``."""
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    check_shape(T_a_b, (4, 4), "T_a_b")
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Assemble a 4×4 float64 pose from a 3×3 rotation and a 3-vector translation (metres)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera pose ``T_world_cam`` (OpenCV axes) at ``eye`` looking at ``target``.

    The camera's z axis points from eye to target and its y axis points down, away from ``up``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along "up": pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye)


def vector_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (rad, in [0, π]) between vectors, broadcast over leading axes of (..., 3) arrays.

    ``atan2(|a×b|, a·b)``, not ``arccos`` of the normalised dot product: near 0 and π arccos turns
    rounding noise of 1e-16 in the cosine into 1e-8 rad, which differs between CPUs; atan2 keeps
    full relative precision everywhere, and needs no normalisation.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def frame_coordinates(d: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coordinates of vectors in rotated frames: the three columns of ``d @ R``, one array each.

    Args:
        d: (..., K, 3) vectors (e.g. points minus a frame origin), in the parent frame.
        R: (..., 3, 3) rotations whose columns are the frames' axes; the leading axes of ``d`` and
            ``R`` broadcast.
    Returns:
        ``(x, y, z)``, each (..., K) and contiguous: ``x = d0·R[0, 0] + d1·R[1, 0] + d2·R[2, 0]``
        and so on, summed in that order (the values ``np.einsum("...kj,...ji->...ki", d, R)``
        gives, bit for bit), without the (..., K, 3) product or its strided column views.
    """
    d, R = np.asarray(d, dtype=np.float64), np.asarray(R, dtype=np.float64)
    dj = [np.ascontiguousarray(d[..., j]) for j in range(3)]
    out = []
    for i in range(3):
        c = dj[0] * R[..., 0, i, None]
        c += dj[1] * R[..., 1, i, None]
        c += dj[2] * R[..., 2, i, None]
        out.append(c)
    return out[0], out[1], out[2]


def rotation_angles(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angles (rad, in [0, π]) of the relative rotations R_aᵀ·R_b, broadcast over leading
    axes of (..., 3, 3) arrays.

    From ``atan2(sin θ, cos θ)``: cos θ = (tr R − 1)/2 and sin θ = |axial part of R|, with
    R = R_aᵀ·R_b, rather than ``arccos`` of the cosine, which loses precision near 0 and π
    (see :func:`vector_angles`).
    """
    R_a, R_b = np.asarray(R_a, dtype=np.float64), np.asarray(R_b, dtype=np.float64)
    cos = (np.einsum("...ij,...ij->...", R_a, R_b) - 1.0) / 2.0

    def rel(i, j):  # (R_aᵀ·R_b)[i, j], without forming the product
        return np.einsum("...k,...k->...", R_a[..., :, i], R_b[..., :, j])

    axial = np.stack([rel(2, 1) - rel(1, 2), rel(0, 2) - rel(2, 0), rel(1, 0) - rel(0, 1)], axis=-1) / 2.0
    return np.arctan2(np.linalg.norm(axial, axis=-1), cos)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """The angle in degrees of the relative rotation between two 3×3 rotation matrices."""
    return float(np.degrees(rotation_angles(R_a, R_b)))
