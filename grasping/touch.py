"""Depth corrected by touch: a finger that stopped on glass says where the glass really is.

The guarded approach (``ExecuteConfig.guarded_approach_n``) stops at the first contact force. When
one finger alone stopped it, short of the planned depth, the grasp had aimed at a surface that lies
behind the real one: the completed depth of transparent objects puts tall glass too low (its
heights regress to the mean, docs/dfnet.md). The pad tip of that finger
(``GraspOutcome.details["touch_world"]``) is a point of the object's real surface. The correction
stretches the heights of the invented region under the touch, above the table (world z = 0), by the
ratio of the touch's height to the height the completion gave there, each pixel along its own ray:
the object's foot stays on the table and its top rises to the touch. (A first version moved the
whole region towards the camera by the touch's depth offset: the foot then floated above the table,
and the validation trials closed on nothing more often, 217 times in 375 attempts against 142 in
297; docs/trials.md.) A grasp planned on the corrected depth was to aim at the object where it is,
instead of landing a finger on it again. Measured, it does not: the stretch grasped 105 of 240
validation objects in 431 attempts and raised the trials' glass RMSE from 0.055 to 0.090 m, as
one touch does not say how tall the rest of the object is. So ``PipelineConfig.touch_max_m`` is off.

What counts as invented: a pixel whose depth the sensor did not measure or measured more than
``changed_m`` away; the region is the connected set of such pixels under the touch, within
``radius_m`` (world, horizontally) of it, as no object of the catalogue is wider. A touch that
lands where nothing was invented (an opaque object, the sensor's own depth), lies behind the
completed surface, or says it is off by more than ``max_shift_m`` in depth (along the optical axis),
changes nothing; no pixel moves more than ``max_shift_m`` towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from transcg.geometry import backproject, check_shape, invert_pose, project, transform_points


@dataclass(frozen=True)
class TouchConfig:
    """How a touch corrects the depth (metres, pixels).

    Attributes:
        max_shift_m: the largest correction trusted, in depth: at the touch (a larger one means
            the touch was on something else, or the object moved) and at every pixel of the region.
        min_shift_m: smaller offsets are left alone (the depth is right to within the pads' travel).
        changed_m: a completed depth this far from the sensor's counts as invented.
        radius_m: the region keeps pixels whose completed point lies within this horizontal
            distance (world xy) of the touch.
        window_px: the touch's pixel looks this far (half-width) for invented pixels.
        min_height_m: a completed height below this at the touch (the table's) is not stretched.
    """

    max_shift_m: float = 0.2
    min_shift_m: float = 0.005
    changed_m: float = 0.01
    radius_m: float = 0.08
    window_px: int = 6
    min_height_m: float = 0.01

    def __post_init__(self) -> None:
        if not 0 <= self.min_shift_m < self.max_shift_m:
            raise ValueError(f"TouchConfig needs 0 <= min_shift_m < max_shift_m, got {self.min_shift_m}, "
                             f"{self.max_shift_m}")
        if not (self.changed_m > 0 and self.radius_m > 0 and self.window_px >= 0 and self.min_height_m > 0):
            raise ValueError(f"TouchConfig needs changed_m > 0, radius_m > 0, window_px >= 0 and min_height_m > 0, "
                             f"got {self.changed_m}, {self.radius_m}, {self.window_px}, {self.min_height_m}")


def touch_corrected(depth_m: np.ndarray, raw_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                    touches_world, config: TouchConfig = TouchConfig()) -> np.ndarray:
    """The completed depth with each touch's invented region stretched up to the touch.

    Args:
        depth_m: (H, W) completed depth, metres (0 = none).
        raw_m: (H, W) the sensor's raw depth of the same frame, metres (0 = missing).
        K: 3×3 intrinsics; T_world_cam: 4×4 camera pose (OpenCV axes).
        touches_world: (N, 3) touch points in the world frame, metres (any order; applied in turn).
    Returns:
        (H, W) float32 depth: a copy, changed only in the touched regions, where each pixel's
        height above the table (world z = 0) is stretched by one factor along its ray.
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
    rays = backproject(np.ones_like(depth), K)  # (H, W, 3): each pixel's point at depth 1
    rise = rays @ T[2, :3]  # world height per unit of depth along each ray: z_world = T[2, 3] + depth · rise
    for p_world in touches:
        region, scale = _touched_region(out, raw, K, T, rays, rise, p_world, config)
        if region is not None:
            # along the ray to the height scale · z (T[2, 3]: the camera's height above the table):
            # depth' = scale · depth + (scale − 1) · T[2, 3] / rise, moved at most max_shift_m towards the camera
            d = out[region]
            stretched = scale * d + (scale - 1.0) * T[2, 3] / rise[region]
            out[region] = np.clip(stretched, np.maximum(d - config.max_shift_m, 1e-3), d)
    return out


def _touched_region(depth, raw, K, T_world_cam, rays, rise, p_world, config: TouchConfig):
    """(mask, height scale) of the invented region under one touch, or (None, 1) when it corrects nothing."""
    h, w = depth.shape
    p_cam = transform_points(invert_pose(T_world_cam), np.reshape(p_world, (1, 3)))
    if p_cam[0, 2] <= 0:
        return None, 1.0
    (u, v), p_cam = project(p_cam, K)[0], p_cam[0]
    cu, cv, r = int(round(u)), int(round(v)), config.window_px
    if not (0 <= cu < w and 0 <= cv < h):
        return None, 1.0
    invented = (depth > 0) & ((raw <= 0) | (np.abs(depth - raw) > config.changed_m))
    labels, _ = ndimage.label(invented)
    rows, cols = slice(max(cv - r, 0), cv + r + 1), slice(max(cu - r, 0), cu + r + 1)
    window = labels[rows, cols]
    found = window[window > 0]
    if found.size == 0:
        return None, 1.0
    label = np.bincount(found).argmax()  # the region that fills most of the touch's window
    under = float(np.median(depth[rows, cols][window == label]))
    shift = under - float(p_cam[2])  # > 0: the invented surface lies behind the touch
    z_under = T_world_cam[2, 3] + under * rise[cv, cu]  # the completion's height there
    if not (config.min_shift_m <= shift <= config.max_shift_m and z_under > config.min_height_m):
        return None, 1.0
    region = (labels == label) & (rise < 0)  # rays that descend towards the table
    xy = transform_points(T_world_cam, depth[region, None] * rays[region])[:, :2]
    region[region] = np.linalg.norm(xy - np.asarray(p_world)[:2], axis=1) <= config.radius_m
    return region, float(p_world[2]) / z_under
