"""Depth maps to camera-frame point clouds for the grasp detector (GraspNet-baseline input)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from transcg.geometry import backproject, check_shape


@dataclass(frozen=True)
class CloudConfig:
    """How a depth map becomes the detector's input cloud.

    Attributes:
        num_points: points returned (GraspNet-baseline uses 20,000); sampled without
            replacement when enough are valid, otherwise all valid points plus repeats.
        depth_min_m, depth_max_m: valid z range along the optical axis (metres).
        box_min, box_max: optional camera-frame axis-aligned workspace box (metres, xyz);
            ``None`` disables the box.
    """

    num_points: int = 20000
    depth_min_m: float = 0.1
    depth_max_m: float = 2.0
    box_min: tuple | None = None
    box_max: tuple | None = None

    def __post_init__(self):
        if self.num_points < 1:
            raise ValueError(f"CloudConfig.num_points must be >= 1, got {self.num_points}")
        if not 0 <= self.depth_min_m < self.depth_max_m:
            raise ValueError(
                f"CloudConfig needs 0 <= depth_min_m < depth_max_m, got {self.depth_min_m}, {self.depth_max_m}"
            )
        if (self.box_min is None) != (self.box_max is None):
            raise ValueError("CloudConfig.box_min and box_max must both be set or both be None")


def valid_pixels(depth_m: np.ndarray, K: np.ndarray, config: CloudConfig,
                 mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project and mask a depth map.

    Args:
        depth_m: H×W float depth in metres (0 = missing).
        K: 3×3 intrinsics for this image size.
        config: the workspace.
        mask: optional H×W bool workspace mask (True = keep).

    Returns:
        (points (M,3) float32 camera frame, flat pixel indices (M,) int64 into H·W).
    """
    depth_m = np.asarray(depth_m)
    check_shape(depth_m, (None, None), "depth_m")
    check_shape(np.asarray(K), (3, 3), "K")
    if not np.all(np.isfinite(depth_m)):
        raise ValueError("depth_m contains NaN or inf; expected finite metres with 0 for missing")
    xyz = backproject(depth_m, K).reshape(-1, 3)
    z = xyz[:, 2]
    keep = (z > config.depth_min_m) & (z < config.depth_max_m)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != depth_m.shape:
            raise ValueError(f"mask must have the depth's shape {depth_m.shape}, got {mask.shape}")
        keep &= mask.reshape(-1)
    if config.box_min is not None:
        keep &= np.all((xyz >= np.asarray(config.box_min)) & (xyz <= np.asarray(config.box_max)), axis=1)
    index = np.nonzero(keep)[0]
    return xyz[index], index


def sample_indices(count: int, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices choosing ``num_points`` of ``count`` items: without replacement when possible,
    otherwise every item once plus random repeats. Raises ValueError when ``count`` is 0."""
    if count == 0:
        raise ValueError("no valid points to sample (empty workspace or depth map)")
    if count >= num_points:
        return rng.choice(count, num_points, replace=False)
    return np.concatenate([np.arange(count), rng.choice(count, num_points - count, replace=True)])


def depth_to_cloud(depth_m: np.ndarray, K: np.ndarray, config: CloudConfig = CloudConfig(),
                   seed: int | np.random.Generator = 0, mask: np.ndarray | None = None,
                   return_indices: bool = False):
    """Camera-frame cloud of ``config.num_points`` points from a depth map.

    Args:
        depth_m: H×W depth in metres (completed, raw or ground truth; 0 = missing).
        K: 3×3 intrinsics for this image size.
        config: workspace and number of points.
        seed: seed or Generator for the sampling (same seed, same points).
        mask: optional H×W bool workspace mask.
        return_indices: also return the flat pixel index of each point (to read labels).

    Returns:
        points (num_points, 3) float32 in metres, camera frame; with ``return_indices`` also
        (num_points,) int64 flat pixel indices.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    points, index = valid_pixels(depth_m, K, config, mask)
    choice = sample_indices(len(points), config.num_points, rng)
    if return_indices:
        return points[choice], index[choice]
    return points[choice]


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the mean of its points). (N,3) -> (M,3) float32, M <= N."""
    points = np.asarray(points)
    check_shape(points, (None, 3), "points")
    if voxel_m <= 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    if len(points) == 0:
        return points.astype(np.float32)
    cells = np.floor(points / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    # one int64 key per voxel, ordered like the (x, y, z) rows: a 1-D unique is ~10x faster
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, i], minlength=len(counts)) for i in range(3)], axis=1)
    return (sums / counts[:, None]).astype(np.float32)


def world_box_mask(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, box_min, box_max) -> np.ndarray:
    """H×W bool: valid pixels whose back-projected world point lies in the box [box_min, box_max]
    (metres, world frame; e.g. the table top region z ∈ [−0.01, 0.4])."""
    xyz = backproject(np.asarray(depth_m), K).reshape(-1, 3).astype(np.float64)
    world = xyz @ np.asarray(T_world_cam)[:3, :3].T + np.asarray(T_world_cam)[:3, 3]
    inside = np.all((world >= np.asarray(box_min)) & (world <= np.asarray(box_max)), axis=1)
    return (inside & (xyz[:, 2] > 0)).reshape(np.asarray(depth_m).shape)
