"""An analytic grasp planner that needs no training: antipodal sampling on the point cloud.

A single view rarely shows both faces that a two-finger grasp closes on, so the sampler works
like this: at sampled cloud points with PCA normals (oriented towards the camera) the gripper
approaches along the inward normal; for ``num_angles`` closing directions the cloud points inside
the closing region (|z| < h/2, x in (−0.01 m, depth), |y| < window in the gripper frame around the
point) are sorted along y, and the contacts are the ends of the *run of points through the
sampled point* whose gaps are all below ``finger_gap_m``: a gap that wide is where a finger can
go down. So a grasp is judged by the jaw opening at its contacts, not by the object's whole width:
the wall of a cup, bowl or beaker at its rim (a few millimetres), the neck of a bottle or flask,
the side of a container are grasps; the full body of the same object is one too when it is
narrow enough. The grasp is centred between the contacts and opened ``width_margin_m`` beyond
them on each side. It is scored by the antipodal force-closure test
(``forceclosure.friction_score``) on the better-seen contact, its normal mirrored for the other
one (the unseen side assumed symmetric); score = 1.1 − μ. The model-free collision and empty
checks and NMS of the detector filter the result. Same interface as the detector:
``plan(points_cam) -> GraspGroup``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from grasping.grasp_collision import ModelFreeCollisionDetector
from grasping.forceclosure import friction_score
from grasping.grasp_group import GraspGroup
from grasping.pointcloud import voxel_downsample
from grasping.robot_model import GRASP_HEIGHT_M
from grasping.views import approach_rotations
from transcg.geometry import check_shape, frame_coordinates



@dataclass(frozen=True)
class AntipodalConfig:
    """Sampler settings (metres)."""

    voxel_m: float = 0.004
    num_candidates: int = 1024
    num_angles: int = 6
    normal_neighbours: int = 16
    neighbourhood: int = 384
    min_width_m: float = 0.002
    max_width_m: float = 0.075  # jaw opening at the contacts; + 2 margins = the 2F-85's 85 mm
    width_margin_m: float = 0.005
    finger_gap_m: float = 0.012  # a gap this wide along the closing axis takes a finger (10 mm)
    depth_m: float = 0.02
    collision_voxel_m: float = 0.01

    def __post_init__(self):
        if not 0 < self.min_width_m < self.max_width_m:
            raise ValueError(f"AntipodalConfig needs 0 < min_width_m < max_width_m, got {self.min_width_m}, {self.max_width_m}")
        if self.num_candidates < 1 or self.normal_neighbours < 3 or self.num_angles < 1:
            raise ValueError("AntipodalConfig needs num_candidates >= 1, normal_neighbours >= 3, num_angles >= 1")


def estimate_normals(points: np.ndarray, neighbours: int = 16) -> np.ndarray:
    """(N, 3) unit PCA normals of a camera-frame cloud, oriented towards the camera (origin)."""
    _, nn = cKDTree(points).query(points, k=min(neighbours, len(points)))
    local = points[nn] - points[nn].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    normals = vecs[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, -points) < 0
    return np.where(flip[:, None], -normals, normals)


class AntipodalPlanner:
    """``planner(points_cam) -> GraspGroup`` (camera frame, best first)."""

    def __init__(self, config: AntipodalConfig = AntipodalConfig()):
        self.config = config

    def plan(self, points_cam: np.ndarray, seed: int = 0, down_cam: np.ndarray | None = None) -> GraspGroup:
        """Grasps for an (N, 3) camera-frame cloud in metres.

        Args:
            down_cam: optional (3,) unit world-down direction in the camera frame: every sampled
                point is then also tried with a straight-down approach (rims of cups and bowls,
                tops of necks: thin edges whose PCA normals point sideways).
        """
        points_cam = np.asarray(points_cam, dtype=np.float64)
        check_shape(points_cam, (None, 3), "points_cam")
        cfg = self.config
        cloud = voxel_downsample(points_cam, cfg.voxel_m).astype(np.float64)
        if len(cloud) < cfg.normal_neighbours:
            return GraspGroup()
        normals = estimate_normals(cloud, cfg.normal_neighbours)
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(cloud), min(cfg.num_candidates, len(cloud)), replace=False)
        _, nbr = cKDTree(cloud).query(cloud[pick], k=min(cfg.neighbourhood, len(cloud)),
                                      distance_upper_bound=0.07)  # (M, K), len(cloud) = none
        grasps = self._candidates(cloud, normals, pick, nbr, -normals[pick])
        if down_cam is not None:
            down = np.broadcast_to(np.asarray(down_cam, dtype=np.float64), (len(pick), 3))
            grasps = grasps + self._candidates(cloud, normals, pick, nbr, down)
        grasps = grasps[np.nonzero(grasps.scores > 0)[0]]
        if len(grasps):
            grasps = ModelFreeCollisionDetector(points_cam, cfg.collision_voxel_m).filter(grasps)
        return grasps.nms()

    __call__ = plan

    def _candidates(self, cloud, normals, pick, nbr, approach) -> GraspGroup:
        """Grasps approaching ``approach`` (M, 3) at the points ``pick`` (M,) with neighbours
        ``nbr`` (M, K) (index ``len(cloud)`` = no neighbour), ``num_angles`` closing axes each."""
        cfg = self.config
        m, a = len(pick), cfg.num_angles
        angle = np.tile(np.arange(a) * np.pi / a, m)
        R = approach_rotations(np.repeat(approach, a, axis=0), angle).reshape(m, a, 3, 3)
        valid = nbr < len(cloud)
        idx = np.where(valid, nbr, 0)
        x, y, z = frame_coordinates((cloud[idx] - cloud[pick][:, None])[:, None], R)  # (M, A, K) each
        window = cfg.max_width_m / 2 + cfg.finger_gap_m  # see past the widest grasp for the gap
        inside = (np.abs(z) < 0.01) & (x > -0.01) & (x < cfg.depth_m) & (np.abs(y) < window) & valid[:, None]
        lo, hi = contact_run(np.where(inside, y, np.inf), cfg.finger_gap_m)  # (M, A) indices into K
        take = lambda arr, i: np.take_along_axis(arr, i[..., None], axis=-1)[..., 0]
        y_lo, y_hi = take(y, lo), take(y, hi)
        width = y_hi - y_lo
        closing = R[..., :, 1]  # (M, A, 3)
        idx = np.broadcast_to(idx[:, None], inside.shape)
        n_lo, n_hi = normals[take(idx, lo)], normals[take(idx, hi)]
        cos = np.maximum(np.abs((n_lo * closing).sum(-1)), np.abs((n_hi * closing).sum(-1)))
        mu = np.sqrt(np.maximum(1 - cos ** 2, 0)) / np.maximum(cos, 1e-9)
        mu_score = friction_score(mu)
        edge = cfg.max_width_m / 2 + cfg.width_margin_m
        ok = (width >= cfg.min_width_m) & (width <= cfg.max_width_m) & (mu_score > 0)
        ok &= take(inside, lo) & take(inside, hi) & (y_lo > -edge) & (y_hi < edge)
        score = np.where(ok, 1.1 - mu_score, 0.0).reshape(-1)
        centre = cloud[pick][:, None] + np.where(ok, (y_lo + y_hi) / 2, 0.0)[..., None] * closing
        return GraspGroup.from_components(score, np.where(ok, width + 2 * cfg.width_margin_m, 0.0).reshape(-1),
                                          GRASP_HEIGHT_M, cfg.depth_m, R.reshape(-1, 3, 3), centre.reshape(-1, 3))


def contact_run(y: np.ndarray, gap_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Ends of the run of closing-axis coordinates through 0 with every gap below ``gap_m``.

    Args:
        y: (..., K) coordinates along the closing axis, metres; ``inf`` marks points to ignore.
            The sampled point itself (y = 0) is expected among them.
    Returns:
        (lo, hi) index arrays (...,) into K of the run's lowest and highest point: the contacts
        of fingers closing from the gaps on either side.
    """
    k = y.shape[-1]
    order = np.argsort(y, axis=-1)
    # the ignored points sort last: only the first ``f`` sorted columns (the most finite points of
    # any row) can hold an end, so the gaps are taken over those; ``f`` >= 1 keeps position 0
    f = max(int(np.isfinite(y).sum(axis=-1).max(initial=0)), 1)
    head = order[..., :f]
    s = np.take_along_axis(y, head, axis=-1)
    finite = np.isfinite(s)
    pad = np.full(s.shape[:-1] + (1,), np.inf)
    with np.errstate(invalid="ignore"):  # inf - inf between ignored points: nan, never an end
        gap_after = np.concatenate([s[..., 1:], pad], axis=-1) - s  # inf after the last point
        gap_before = s - np.concatenate([-pad, s[..., :-1]], axis=-1)
    hi_end = finite & (s >= 0) & (gap_after >= gap_m)
    lo_end = finite & (s <= 0) & (gap_before >= gap_m)
    hi_pos = np.where(hi_end, np.arange(f), k).min(axis=-1)  # k: no end, the last sorted point
    lo_pos = np.maximum(np.where(lo_end, np.arange(f), -1).max(axis=-1), 0)
    take = lambda i: np.take_along_axis(order, i[..., None], axis=-1)[..., 0]
    return take(lo_pos), take(np.minimum(hi_pos, k - 1))
