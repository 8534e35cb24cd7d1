"""Depth corrected by touch: a finger that stopped on glass says where the glass really is.

The guarded approach (``ExecuteConfig.guarded_approach_n``) stops at the first contact force. When
one finger alone stopped it, short of the planned depth, the grasp had aimed at a surface that lies
behind the real one: the completed depth of transparent objects sits behind the truth on tall
glass (docs/dfnet.md). The pad tip of that finger (``GraspOutcome.details["touch_world"]``) is a
point of the object's real surface. The depth source invents the object's depth where the sensor
failed, and invents it with one error for the whole object far more than pixel by pixel, so the
correction moves the whole invented region around the touch towards the camera, along its rays, by
the depth the touch says it is off. A grasp planned on the corrected depth then aims at the object
where it is, instead of landing a finger on it again.

What counts as invented: a pixel whose depth the sensor did not measure or measured more than
``changed_m`` away; the region is the connected set of such pixels under the touch, within
``radius_m`` (world, horizontally) of it, as no object of the catalogue is wider. A touch that
lands where nothing was invented (an opaque object, the sensor's own depth), or says the depth is
off by more than ``max_shift_m`` or towards the back, changes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from transcg.geometry import backproject, check_shape


@dataclass(frozen=True)
class TouchConfig:
    """How a touch corrects the depth (metres, pixels).

    Attributes:
        max_shift_m: the largest correction trusted (a larger one means the touch was on
            something else, or the object moved).
        min_shift_m: smaller offsets are left alone (the depth is right to within the pads' travel).
        changed_m: a completed depth this far from the sensor's counts as invented.
        radius_m: the region keeps pixels whose completed point lies within this horizontal
            distance (world xy) of the touch.
        window_px: the touch's pixel looks this far (half-width) for invented pixels.
    """

    max_shift_m: float = 0.2
    min_shift_m: float = 0.005
    changed_m: float = 0.01
    radius_m: float = 0.08
    window_px: int = 6

    def __post_init__(self) -> None:
        if not 0 <= self.min_shift_m < self.max_shift_m:
            raise ValueError(f"TouchConfig needs 0 <= min_shift_m < max_shift_m, got {self.min_shift_m}, "
                             f"{self.max_shift_m}")
        if not (self.changed_m > 0 and self.radius_m > 0 and self.window_px >= 0):
            raise ValueError(f"TouchConfig needs changed_m > 0, radius_m > 0 and window_px >= 0, got "
                             f"{self.changed_m}, {self.radius_m}, {self.window_px}")


def touch_corrected(depth_m: np.ndarray, raw_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                    touches_world, config: TouchConfig = TouchConfig()) -> np.ndarray:
    """The completed depth with each touch's invented region moved onto the touch.

    Args:
        depth_m: (H, W) completed depth, metres (0 = none).
        raw_m: (H, W) the sensor's raw depth of the same frame, metres (0 = missing).
        K: 3×3 intrinsics; T_world_cam: 4×4 camera pose (OpenCV axes).
        touches_world: (N, 3) touch points in the world frame, metres (any order; applied in turn).
    Returns:
        (H, W) float32 depth: a copy, changed only in the touched regions (each by one z-shift,
        i.e. along the pixels' rays).
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    check_shape(depth, (None, None), "depth_m")
    raw = np.asarray(raw_m, dtype=np.float32)
    check_shape(raw, depth.shape, "raw_m")
    touches = np.asarray(touches_world, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(touches)):
        raise ValueError("touches_world must be finite")
    out = depth.copy()
    if len(touches) == 0:
        return out
    T = np.asarray(T_world_cam, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    for p_world in touches:
        region, shift = _touched_region(out, raw, K, T, p_world, config)
        if region is not None:
            out[region] = out[region] - shift
    return out


def _touched_region(depth, raw, K, T_world_cam, p_world, config: TouchConfig):
    """(mask, z-shift) of the invented region under one touch, or (None, 0) when it corrects nothing."""
    h, w = depth.shape
    p_cam = np.linalg.inv(T_world_cam)[:3] @ np.append(p_world, 1.0)
    if p_cam[2] <= 0:
        return None, 0.0
    u, v = (K @ (p_cam / p_cam[2]))[:2]
    cu, cv, r = int(round(u)), int(round(v)), config.window_px
    if not (0 <= cu < w and 0 <= cv < h):
        return None, 0.0
    invented = (depth > 0) & ((raw <= 0) | (np.abs(depth - raw) > config.changed_m))
    labels, _ = ndimage.label(invented)
    window = labels[max(cv - r, 0):cv + r + 1, max(cu - r, 0):cu + r + 1]
    found = window[window > 0]
    if found.size == 0:
        return None, 0.0
    label = np.bincount(found).argmax()  # the region that fills most of the touch's window
    near = window == label
    under = depth[max(cv - r, 0):cv + r + 1, max(cu - r, 0):cu + r + 1][near]
    shift = float(np.median(under)) - float(p_cam[2])  # > 0: the invented surface lies behind the touch
    if not config.min_shift_m <= shift <= config.max_shift_m:
        return None, 0.0
    region = labels == label
    points = backproject(np.where(region, depth, 0.0), K)  # (H, W, 3) camera frame
    xy = points[region] @ T_world_cam[:3, :3].T[:, :2] + T_world_cam[:2, 3]
    keep = np.linalg.norm(xy - np.asarray(p_world)[:2], axis=1) <= config.radius_m
    region[region] = keep
    return region, shift
