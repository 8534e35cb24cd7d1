"""The table plane from raw depth (RANSAC), and depth ⇄ height above it along each pixel's ray.

A table-top view's raw depth is right on the table (the sensor fails on the glass, not on the
cloth), so the plane fitted to it is a frame that hardly moves with the camera: a glass is 0–0.3 m
above it from every viewpoint, where its depth runs 0.4–1.5 m. :class:`transcg.gated_dfnet.GatedHeightDFNet`
predicts that height and turns it back into depth here.

Convention (camera frame, OpenCV: x right, y down, z forward, metres): the plane is
``n·X = d`` with ``n`` the unit normal pointing *away from* the camera (into the table) and
``d > 0`` the camera's distance to the plane. A point at height ``h`` above the table (towards the
camera) has ``n·X = d − h``; on the ray ``X = z·r`` of pixel (u, v), ``r = K⁻¹ [u, v, 1]``
(so ``r_z = 1`` and ``z`` is depth), that gives the closed form

    z = (d − h) / (n·r),        h = d − z·(n·r).

(The same as ``n'·X = d' + h`` with the upward normal ``n' = −n`` and ``d' = −d``.) A ray that runs
nearly parallel to the plane (``n·r`` small) or a height at or above the camera (``h ≥ d``) has no
such depth: :func:`depth_from_height` flags those pixels instead of returning inf or NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch



@dataclass(frozen=True)
class PlaneFitConfig:
    """RANSAC settings of :func:`fit_table_plane`.

    Attributes:
        iterations: plane hypotheses drawn (3 points each).
        inlier_m: a point within this distance of a hypothesis supports it, metres (the D435's
            table error is 2–3 mm at 0.7 m, its glass error centimetres).
        max_points: valid pixels subsampled for the hypotheses' vote (speed).
        min_points: fewer valid pixels than this: no fit.
        min_inlier_fraction: the best plane must hold this share of the valid pixels.
        min_facing: |cos| between the normal and the optical axis below this: a plane seen nearly
            edge-on (a box side, a wall), never the table of a top-down view; such hypotheses lose.
        min_distance_m: the camera must be at least this far from the plane.
        seed: the hypotheses' random seed (the fit is deterministic).
    """

    iterations: int = 96
    inlier_m: float = 0.01
    max_points: int = 2048
    min_points: int = 200
    min_inlier_fraction: float = 0.2
    min_facing: float = 0.2
    min_distance_m: float = 0.1
    seed: int = 0

    def __post_init__(self):
        if self.iterations < 1 or self.max_points < 3 or self.min_points < 3:
            raise ValueError("PlaneFitConfig: iterations >= 1, max_points >= 3 and min_points >= 3")
        if not self.inlier_m > 0 or not self.min_distance_m > 0:
            raise ValueError("PlaneFitConfig: inlier_m and min_distance_m must be > 0 m")
        for name in ("min_inlier_fraction", "min_facing"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"PlaneFitConfig.{name} must be in [0, 1), got {getattr(self, name)}")


@dataclass(frozen=True)
class TablePlane:
    """A fitted plane ``normal·X = distance_m`` (see the module docstring) and whether the fit held.

    ``ok`` False: too few valid pixels or no plane held enough of them; the plane is then a
    placeholder (fronto-parallel at the median depth, or 1 m) that callers must not trust: they fall
    back to the sensor's depth. ``inlier_fraction`` is the share of valid pixels within
    ``inlier_m`` of the plane.
    """

    normal: tuple[float, float, float]
    distance_m: float
    ok: bool
    inlier_fraction: float = 0.0

    def as_array(self) -> np.ndarray:
        """(4,) float32 ``[nx, ny, nz, d]``."""
        return np.array([*self.normal, self.distance_m], dtype=np.float32)


def camera_tilt_deg(plane: TablePlane) -> float:
    """Degrees between the camera's optical axis and the table's normal: 0 looking straight down on
    the table, 90 looking along it. The completion's glass error grows with it (docs/dfnet.md)."""
    normal = np.asarray(plane.normal, dtype=np.float64)
    return float(np.degrees(np.arccos(min(1.0, abs(normal[2]) / np.linalg.norm(normal)))))


def fit_table_plane(depth_m: np.ndarray, K: np.ndarray, config: PlaneFitConfig = PlaneFitConfig()) -> TablePlane:
    """The dominant camera-facing plane of an (H, W) raw depth map (metres, 0 = missing), by RANSAC.

    K: 3×3 intrinsics at the depth map's size. Hypotheses from 3 random valid points vote with up
    to ``max_points`` pixels; the best is refined by least squares (SVD) on its inliers among all
    valid pixels. Deterministic for a given ``config.seed``. Never raises on content: a failed fit
    returns ``ok=False`` (see :class:`TablePlane`).
    """
    points = _valid_points(depth_m, K)
    if len(points) < config.min_points:
        return _failed(points)
    rng = np.random.default_rng(config.seed)
    # the vote and the refinement on subsamples: the plane's 4 numbers need no 76,800 pixels
    points = _subsample(points, REFINE_POINTS_PER_VOTER * config.max_points, rng)
    voters = _subsample(points, config.max_points, rng)
    normals, dists = _hypotheses(voters, rng, config)
    if len(normals) == 0:
        return _failed(points)
    votes = (np.abs(voters @ normals.T - dists) < config.inlier_m).sum(axis=0)
    best = int(np.argmax(votes))
    normal, dist = _refine(points, normals[best], dists[best], config.inlier_m)
    fraction = float(np.mean(np.abs(points @ normal - dist) < config.inlier_m))
    ok = fraction >= config.min_inlier_fraction and dist >= config.min_distance_m and abs(normal[2]) >= config.min_facing
    if not ok:
        return _failed(points, fraction)
    return TablePlane(tuple(float(v) for v in normal), float(dist), True, fraction)


#: The refinement's subsample, in multiples of ``PlaneFitConfig.max_points``.
REFINE_POINTS_PER_VOTER = 4


def _valid_points(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) float64 camera-frame points of the valid (> 0, finite) pixels of an (H, W) map."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth_m must have shape (H, W), got {depth.shape}")
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    K = np.asarray(K, dtype=np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points[rng.choice(len(points), n, replace=False)] if len(points) > n else points


def _hypotheses(points: np.ndarray, rng: np.random.Generator, config: PlaneFitConfig):
    """(M, 3) unit normals pointing away from the camera and (M,) distances of the non-degenerate,
    camera-facing 3-point planes of ``config.iterations`` draws."""
    triples = points[rng.integers(0, len(points), size=(config.iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-9
    normals = normals[keep] / length[keep, None]
    dists = np.einsum("ij,ij->i", normals, triples[keep, 0])
    normals = normals * np.where(dists < 0, -1.0, 1.0)[:, None]  # away from the camera: d > 0
    dists = np.abs(dists)
    facing = np.abs(normals[:, 2]) >= config.min_facing
    return normals[facing], dists[facing]


def _refine(points: np.ndarray, normal: np.ndarray, dist: float, inlier_m: float) -> tuple[np.ndarray, float]:
    """Least-squares plane (SVD) through ``points`` within ``inlier_m`` of (normal, dist), oriented as it."""
    inliers = points[np.abs(points @ normal - dist) < inlier_m]
    if len(inliers) < 3:
        return normal, float(dist)
    centre = inliers.mean(axis=0)
    refined = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    refined = refined if refined @ normal >= 0 else -refined
    return refined, float(refined @ centre)


def _failed(points: np.ndarray, fraction: float = 0.0) -> TablePlane:
    depth = float(np.median(points[:, 2])) if len(points) else 1.0
    return TablePlane((0.0, 0.0, 1.0), depth, False, fraction)


def pixel_rays(fx, fy, cx, cy, height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) rays ``K⁻¹ [u, v, 1]`` (z component 1) in ``like``'s dtype and device.

    fx, fy, cx, cy: (B,) tensors or floats, pixels at this H×W.
    """
    def param(value):
        return torch.as_tensor(value, dtype=like.dtype, device=like.device).reshape(-1, 1, 1)

    v, u = torch.meshgrid(torch.arange(height, dtype=like.dtype, device=like.device),
                          torch.arange(width, dtype=like.dtype, device=like.device), indexing="ij")
    x = (u - param(cx)) / param(fx)
    y = (v - param(cy)) / param(fy)
    x, y = torch.broadcast_tensors(x, y)
    return torch.stack([x, y, torch.ones_like(x)], dim=1)


#: Rays closer than this to the plane's direction (cos of the angle to the plane, |r| normalised)
#: get no depth from a height: near-grazing, a millimetre of height is centimetres of depth.
MIN_RAY_COS = 0.05


def depth_from_height(height_m: torch.Tensor, plane: torch.Tensor, rays: torch.Tensor,
                      min_cos: float = MIN_RAY_COS) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth of the points ``height_m`` above the plane on each pixel's ray.

    Args:
        height_m: (B, H, W) metres above the table.
        plane: (B, 4) ``[n, d]`` (see the module docstring).
        rays: (B, 3, H, W) from :func:`pixel_rays`.
        min_cos: rays within this cosine of the plane's direction are not valid.

    Returns:
        (depth (B, H, W) metres, valid (B, H, W) bool); depth is 0 where not valid (the ray runs
        nearly parallel to the plane or away from it, or the height is at the camera or beyond),
        never inf or NaN; gradients flow only through valid pixels.
    """
    normal, dist = plane[:, :3, None, None], plane[:, 3, None, None]
    facing = (normal * rays).sum(dim=1)
    reach = dist - height_m
    valid = (facing > min_cos * rays.norm(dim=1)) & (reach > 1e-3)
    depth = torch.where(valid, reach / torch.where(valid, facing, torch.ones_like(facing)), torch.zeros_like(reach))
    return depth, valid


def height_from_depth(depth_m: torch.Tensor, plane: torch.Tensor, rays: torch.Tensor) -> torch.Tensor:
    """(B, H, W) height above the plane, metres, of each pixel's point at depth ``depth_m`` (B, H, W)."""
    normal, dist = plane[:, :3, None, None], plane[:, 3, None, None]
    return dist - depth_m * (normal * rays).sum(dim=1)
