"""The grasping pipeline of the paper: depth source -> point cloud -> grasp planner -> best grasp.

``GraspPipeline(PipelineConfig(depth="inpaint", detector="analytic"))`` is a *policy* for
:func:`grasping.trials.run_experiment`: ``pipeline(frame) -> world-frame Grasp | None``.

Depth sources (what the detector sees; ``grasping.depth_sources``, each a
``transcg.completion.DepthCompletion``):

- ``raw``: the sensor's depth as captured (holes and wrong depth on glass).
- ``dfnet``: DFNet-completed depth (``transcg.infer.DepthCompleter``: scale to 320×240, refine,
  scale back), needs trained weights.
- ``gt``: the simulator's exact depth (an oracle; not available on the real robot).
- ``inpaint``: a classical baseline: OpenCV ``cv2.inpaint`` (Telea) of the missing pixels.
- ``degraded:key=value,...``: the exact depth with controlled errors (``grasping.degraded``).

In simulation every call also records, in ``last``, the glass RMSE of the depth and the share of
the cloud lying more than 3 cm in front of the true surface (``phantom_fraction``).

Planners: ``analytic`` (``grasping.baseline.AntipodalPlanner``, no training needed) or ``learned``
(``grasping.detector.GraspDetector`` weights). The cloud is cut to a world-frame workspace box
above the table: the table itself is left out, so that the planner's candidates fall on the
objects, and a grasp is instead rejected when its closed fingertips would go below the table top.
The best grasp is the highest-scoring one that is collision-free (the planners' model-free check
against the objects), clear of the table, points its approach downwards enough for an arm reaching
over the table, fits the gripper and, when a ``reachable`` test is given, can be reached.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

from grasping.clearance import body_hits
from grasping.depth_sources import (DEPTH_SOURCES, INPAINT_UNITS_PER_M, MissingWeightsError, FrameDepth,  # noqa: F401
                                    build_completion, check_depth_spec, cloud_phantom_fraction, glass_rmse,
                                    inpaint_depth)
from grasping.device_protocols import Frame
from grasping.execute import PRESHAPE_MARGIN_M
from grasping.grasp_group import Grasp, GraspGroup
from grasping.pointcloud import CloudConfig, depth_to_cloud, voxel_downsample
from grasping.robot_model import GRIPPER_STROKE_M, PAD_TIP_ADVANCE_M
from grasping.touch import TouchConfig, touch_corrected
from transcg.geometry import backproject, transform_points

DETECTORS = ("analytic", "learned")
DETECTOR_TRAINING_HINT = ("train the detector with `python scripts/train_grasp.py data --data runs/grasp_data` "
                          "then `python scripts/train_grasp.py train --data runs/grasp_data --out runs/grasp_cpu` "
                          "and copy runs/grasp_cpu/model.safetensors to grasping/weights/detector.safetensors, "
                          "or pass --detector-weights runs/grasp_cpu/model.safetensors")


def default_detector_weights() -> Path:
    """Where the project's default learned-detector weights live (``grasping/weights/``)."""
    return Path(str(resources.files("grasping"))) / "weights" / "detector.safetensors"


@dataclass(frozen=True)
class PipelineConfig:
    """Choices of the pipeline.

    Attributes:
        depth: one of :data:`DEPTH_SOURCES` or a degraded-oracle spec (``grasping.depth_sources``);
            detector: one of :data:`DETECTORS`.
        dfnet_weights, detector_weights: weight files (``None`` = the packaged defaults).
        device: torch device of DFNet, the learned detector and plug-ins (``"cpu"``, ``"cuda"``;
            ``None``: each one's default, CUDA when available for DFNet and the detector).
        num_points: cloud size handed to the planner.
        workspace_min, workspace_max: world-frame box (metres) the cloud is cut to.
        max_approach_z: largest world-z component of the approach direction (x axis); -0.5 keeps
            approaches at least 30 degrees below horizontal (a side approach sweeps the fingers
            through the neighbours).
        max_width_m: widest grasp opening kept: the 2F-85's 85 mm stroke less 5 mm a side, so the
            fingers still open past the contacts (a grasp wider than that closes from a full
            opening with no clearance and slips off: the beer mug at 80 mm in the paper run). The
            planners judge a grasp by the jaw opening at its contacts (a rim, a neck), not the
            object's width.
        min_tip_z_m: lowest world z of the closed fingertips (the table top is z = 0; the cloud
            excludes the table, so this replaces the table part of the collision check).
        tip_advance_m: how far the 2F-85's pad tips move forward along the approach on closing.
        top_down_variants: also offer each grasp turned about its closing axis so that it
            approaches as steeply downwards as that axis allows (same contacts, new approach),
            collision-checked against the cloud like the planner's own grasps.
        width_penalty_per_m: the ranking score is the grasp score minus this times the opening:
            among equally scored grasps the narrower wins. A rim or a neck is clamped from both
            sides; a glass body grasped across its whole width meets the pads in two lines on
            thin curved walls and slips out during the hold (measured on the flute and the milk
            bottle in cluttered scenes). 2 per metre: an 8 cm opening costs 0.16, less than one
            friction class (0.2).
        body_clearance: keep only grasps whose gripper body and wrist clear the cloud and the
            table (``grasping.clearance``: what hits tall bottles and flutes), and whose fingers
            clear the cloud at the opening they descend with (:func:`fingers_clear`).
        preshape_margin_m: that opening beyond the grasp width (``ExecuteConfig.preshape_margin_m``).
        ray_approach_max_deg: keep only grasps approaching within this many degrees of the camera
            ray through their contact centre, and offer each grasp turned about its closing axis to
            approach along that ray (:func:`ray_variants`); None: any approach (Table V's planner).
            A depth error moves a point along its own ray, so a grasp along the ray meets the object
            earlier or later on its own approach axis, where the fingers' length absorbs it,
            instead of closing beside it (issue 27; docs/trials.md#planner-options).
        avoid_failed_m: a grasp whose contact centre lies within this distance (metres, world
            frame) of one that failed earlier in the experiment is not chosen again (the policy
            hears each outcome through :meth:`GraspPipeline.report`). A scene an attempt left
            still gives the same frame again, and the same depth and grasp with it; a real cell
            would not repeat a grasp that just failed. None: off (Table V's planner).
        touch_max_m: correct the depth by where a finger was stopped (``grasping.touch``): after a
            guarded approach that one finger stopped short on an object, the heights of that
            object's invented depth are stretched up to the touch in every later frame of the
            experiment, no pixel by more than this many metres of depth. Needs
            ``--guarded-approach`` (the touches come from it). None: off (measured, it does not
            pay: docs/trials.md#planner-options).
        max_candidates: at most this many ranked grasps are tested for reachability.
        min_score: grasps scoring below this are ignored.
    """

    depth: str = "inpaint"
    detector: str = "analytic"
    dfnet_weights: str | None = None
    detector_weights: str | None = None
    device: str | None = None
    num_points: int = 20000
    workspace_min: tuple = (-0.3, -0.3, 0.004)
    workspace_max: tuple = (0.3, 0.3, 0.35)
    max_approach_z: float = -0.5
    max_width_m: float = GRIPPER_STROKE_M - 0.01
    min_tip_z_m: float = 0.01
    tip_advance_m: float = PAD_TIP_ADVANCE_M
    top_down_variants: bool = True
    width_penalty_per_m: float = 2.0
    body_clearance: bool = True
    preshape_margin_m: float = PRESHAPE_MARGIN_M
    ray_approach_max_deg: float | None = None
    avoid_failed_m: float | None = None
    touch_max_m: float | None = None
    max_candidates: int = 50
    min_score: float = 0.0

    def __post_init__(self) -> None:
        check_depth_spec(self.depth)
        if self.detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {self.detector!r}")
        if self.num_points < 1 or self.max_candidates < 1:
            raise ValueError("num_points and max_candidates must be >= 1")
        if self.avoid_failed_m is not None and not self.avoid_failed_m > 0:
            raise ValueError(f"avoid_failed_m must be > 0 metres or None, got {self.avoid_failed_m}")
        if self.touch_max_m is not None:
            TouchConfig(max_shift_m=self.touch_max_m)  # raises on a bound it cannot use
        if self.ray_approach_max_deg is not None and not 0 < self.ray_approach_max_deg <= 90:
            raise ValueError(f"ray_approach_max_deg must be in (0, 90] degrees or None, got {self.ray_approach_max_deg}")
        if not all(a < b for a, b in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"workspace_min {self.workspace_min} must be below workspace_max "
                             f"{self.workspace_max} on every axis")


#: The PipelineConfig fields a command line's ``--planner`` sets (the others have flags of their own).
PLANNER_OPTIONS = tuple(f.name for f in fields(PipelineConfig)
                        if f.name not in ("depth", "detector", "dfnet_weights", "detector_weights", "device"))


def parse_planner_options(text: str) -> dict:
    """``"ray_approach_max_deg=30,max_candidates=20"`` -> ``{"ray_approach_max_deg": 30, ...}``.

    Values are JSON (``none`` is ``null``; lists become tuples); every name must be one of
    :data:`PLANNER_OPTIONS` and the values must make a valid :class:`PipelineConfig`. An empty
    text is ``{}``. Raises ValueError naming the option otherwise.
    """
    options = {}
    for item in filter(None, (part.strip() for part in re.split(r",\s*(?=[A-Za-z_]\w*\s*=)", str(text).strip()))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in PLANNER_OPTIONS:
            raise ValueError(f"--planner takes NAME=VALUE with NAME one of {', '.join(PLANNER_OPTIONS)}; got {item!r}")
        value = value.strip()
        try:
            parsed = json.loads("null" if value.lower() == "none" else value)
        except json.JSONDecodeError:
            raise ValueError(f"--planner {name}: {value!r} is not a number, true/false, none or a [list]") from None
        options[name] = tuple(parsed) if isinstance(parsed, list) else parsed
    check_planner_options(options)
    return options


def check_planner_options(options: dict) -> None:
    """Raise ValueError unless ``options`` (PipelineConfig overrides) name :data:`PLANNER_OPTIONS` only
    and make a valid :class:`PipelineConfig`."""
    unknown = sorted(set(options) - set(PLANNER_OPTIONS))
    if unknown:
        raise ValueError(f"planner options {unknown} are not among {', '.join(PLANNER_OPTIONS)}")
    PipelineConfig(depth="raw", **options)


def make_depth_source(name: str, dfnet_weights=None, device: str | None = None) -> FrameDepth:
    """``frame (, seed) -> H×W float32 depth (metres)`` for a depth spec: one of
    :data:`DEPTH_SOURCES` or a degraded oracle (``grasping.depth_sources``), built through the
    ``transcg.completion`` protocol.

    Raises:
        MissingWeightsError: ``dfnet`` without weights (names the training script).
    """
    return FrameDepth(build_completion(name, dfnet_weights, device))


def make_planner(name: str, weights=None, device: str | None = None) -> Callable[..., GraspGroup]:
    """``plan(points_cam (N,3), seed) -> GraspGroup`` for ``analytic`` or ``learned``."""
    if name == "analytic":
        from grasping.baseline import AntipodalPlanner

        return AntipodalPlanner().plan
    if name == "learned":
        from grasping.detector import GraspDetector

        path = Path(weights) if weights is not None else default_detector_weights()
        if not path.is_file():
            raise MissingWeightsError(f"--detector learned needs detector weights, but {path} does "
                                      f"not exist: {DETECTOR_TRAINING_HINT}; meanwhile use "
                                      f"--detector analytic")
        return GraspDetector.load(path, device=device).detect
    raise ValueError(f"detector must be one of {DETECTORS}, got {name!r}")


def workspace_mask(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, lo, hi) -> np.ndarray:
    """H×W bool: pixels whose back-projected point lies in the world-frame box [lo, hi]."""
    xyz_world = transform_points(np.asarray(T_world_cam, dtype=np.float64),
                                 backproject(depth_m, K).reshape(-1, 3))
    inside = np.all((xyz_world >= np.asarray(lo)) & (xyz_world <= np.asarray(hi)), axis=1)
    return inside.reshape(depth_m.shape) & (depth_m > 0)


def contact_centres(grasps: GraspGroup) -> np.ndarray:
    """(N, 3) each grasp's contact centre ``t + depth·x``, the TCP position, in the grasps' frame."""
    return grasps.translations + grasps.depths[:, None] * grasps.rotations[:, :, 0]


def turned_variants(grasps: GraspGroup, directions_cam: np.ndarray, min_tilt: float = 0.3) -> GraspGroup:
    """Each grasp turned about its closing (y) axis to approach as close to its direction as that axis
    allows; the contact centre ``t + depth·x`` is kept. Grasps whose closing axis is within
    ``asin(min_tilt)`` of their direction are left out.

    Args:
        grasps: camera-frame grasps.
        directions_cam: unit approach directions in the camera frame, (3,) for every grasp or (N, 3).
    """
    R = grasps.rotations
    directions = np.broadcast_to(np.asarray(directions_cam, dtype=np.float64), (len(grasps), 3))
    y = R[:, :, 1]
    x = directions - np.einsum("ij,ij->i", y, directions)[:, None] * y
    norm = np.linalg.norm(x, axis=1)
    keep = np.nonzero(norm >= min_tilt)[0]
    if len(keep) == 0:
        return GraspGroup()
    x, y = x[keep] / norm[keep, None], y[keep]
    depth = grasps.depths[keep]
    centre = contact_centres(grasps)[keep]
    R_new = np.stack([x, y, np.cross(x, y)], axis=2)
    return GraspGroup.from_components(grasps.scores[keep], grasps.widths[keep], grasps.heights[keep], depth,
                                      R_new, centre - depth[:, None] * x, grasps.object_ids[keep])


def top_down_variants(grasps: GraspGroup, T_world_cam: np.ndarray, min_tilt: float = 0.3) -> GraspGroup:
    """:func:`turned_variants` approaching straight down (world -z). Camera frame in and out."""
    down_cam = np.asarray(T_world_cam, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    return turned_variants(grasps, down_cam, min_tilt)


def contact_rays(grasps: GraspGroup) -> np.ndarray:
    """(N, 3) unit camera rays through each grasp's contact centre (camera frame)."""
    centre = contact_centres(grasps)
    return centre / np.linalg.norm(centre, axis=1, keepdims=True)


def ray_variants(grasps: GraspGroup, min_tilt: float = 0.3) -> GraspGroup:
    """:func:`turned_variants` approaching along the camera ray through each contact centre."""
    return turned_variants(grasps, contact_rays(grasps), min_tilt)


def ray_angles_deg(grasps: GraspGroup) -> np.ndarray:
    """(N,) degrees between each grasp's approach (x) and the camera ray through its contact centre."""
    cosine = np.einsum("ij,ij->i", grasps.rotations[:, :, 0], contact_rays(grasps))
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


#: Voxel size (metres) of the cloud the gripper-body and finger checks count points in.
CLEARANCE_VOXEL_M = 0.005


def body_clear(grasps: GraspGroup, T_world_cam: np.ndarray, voxels_cam: np.ndarray,
               max_points: int = 2) -> np.ndarray:
    """(N,) bool: the 2F-85's knuckles, base and the UR wrist behind each grasp hold at most
    ``max_points`` points of ``voxels_cam`` (the scene cloud at ``CLEARANCE_VOXEL_M`` voxels, camera
    frame) and stay above the table (``grasping.clearance``)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    T_cam_tcp = np.tile(np.eye(4), (len(grasps), 1, 1))
    T_cam_tcp[:, :3, :3] = grasps.rotations
    T_cam_tcp[:, :3, 3] = contact_centres(grasps)
    points = transform_points(T, np.asarray(voxels_cam, dtype=np.float64))
    counts, below = body_hits(points, T @ T_cam_tcp)
    return (counts <= max_points) & ~below


def fingers_clear(grasps: GraspGroup, voxels_cam: np.ndarray, preshape_margin_m: float,
                  max_points: int = 0) -> np.ndarray:
    """(N,) bool: the fingers, opened ``preshape_margin_m`` wider than each grasp as they descend,
    hold at most ``max_points`` points of ``voxels_cam`` (the scene cloud at ``CLEARANCE_VOXEL_M``
    voxels, camera frame).

    The planner's own check puts the fingers at the grasp width; the gripper comes down wider, so
    a finger meant to enter a bottle's neck or a cup beside a rim lands on the far wall unless
    that wider opening fits (measured: 3 of the 6 oracle failures in the paper run).
    """
    from grasping.grasp_collision import GripperGeometry, count_gripper_points  # torch: loaded on first use

    hits, _ = count_gripper_points(voxels_cam, grasps.rotations, grasps.translations,
                                   grasps.widths + preshape_margin_m, grasps.heights, grasps.depths,
                                   GripperGeometry(approach_dist=0.0))
    return hits <= max_points


def select_grasp(grasps: GraspGroup, T_world_cam: np.ndarray, config: PipelineConfig,
                 reachable: Callable[[Grasp], bool] | None = None,
                 cloud_cam: np.ndarray | None = None, failed_world: np.ndarray | None = None) -> Grasp | None:
    """The best-ranked grasp that points downwards enough, fits the gripper, keeps its body
    clear of the cloud and the table (when ``cloud_cam`` is given) and, if tested, is reachable;
    returned in the world frame.

    Args:
        grasps: camera-frame grasps sorted best first (already collision-filtered).
        reachable: optional ``world-frame Grasp -> bool`` (e.g. the arm's IK check of the grasp).
        cloud_cam: (P, 3) the scene cloud the grasps were planned on (camera frame, metres).
        failed_world: (F, 3) contact centres (world frame, metres) of grasps that failed; with
            ``config.avoid_failed_m`` no grasp within that distance of one is chosen.
    """
    if len(grasps) == 0:
        return None
    T = np.asarray(T_world_cam, dtype=np.float64)
    approach_world = grasps.rotations[:, :, 0] @ T[:3, :3].T
    tips = grasps.translations + (grasps.depths + config.tip_advance_m)[:, None] * grasps.rotations[:, :, 0]
    tip_z = (tips @ T[:3, :3].T + T[:3, 3])[:, 2] - grasps.heights / 2 * np.abs(
        (grasps.rotations[:, :, 2] @ T[:3, :3].T)[:, 2])
    ok = ((approach_world[:, 2] <= config.max_approach_z) & (grasps.scores >= config.min_score)
          & (grasps.widths <= config.max_width_m) & (tip_z >= config.min_tip_z_m))
    if config.ray_approach_max_deg is not None:
        ok &= ray_angles_deg(grasps) <= config.ray_approach_max_deg
    if config.avoid_failed_m is not None and failed_world is not None and len(failed_world):
        centres = contact_centres(grasps) @ T[:3, :3].T + T[:3, 3]
        gaps = np.linalg.norm(centres[:, None] - np.asarray(failed_world, dtype=np.float64)[None], axis=-1)
        ok &= gaps.min(axis=1) > config.avoid_failed_m
    rank = grasps.scores - config.width_penalty_per_m * grasps.widths
    idx = np.nonzero(ok)[0]
    idx = idx[np.argsort(-rank[idx], kind="stable")]
    tested = 0
    for i in _clear_in_rank_order(grasps, idx, T, config, cloud_cam):
        grasp = grasps.grasp(i).transformed(T)
        if reachable is None or reachable(grasp):
            return grasp
        tested += 1
        if tested == config.max_candidates:
            break
    return None


#: Ranked grasps whose clearance is checked at a time: the best few usually pass, and the body check
#: of every candidate (hundreds × the cloud) was a quarter of a planning step (scripts/bench_trials.py).
CLEARANCE_CHUNK = 32


def _clear_in_rank_order(grasps: GraspGroup, idx: np.ndarray, T_world_cam: np.ndarray, config: PipelineConfig,
                         cloud_cam: np.ndarray | None):
    """The indices ``idx`` (rank order) of the grasps that pass :func:`body_clear` and
    :func:`fingers_clear` (all of ``idx`` without a cloud or ``config.body_clearance``), checked
    :data:`CLEARANCE_CHUNK` at a time as the caller asks for more."""
    if cloud_cam is None or not config.body_clearance or not len(idx):
        yield from idx
        return
    voxels = voxel_downsample(np.asarray(cloud_cam), CLEARANCE_VOXEL_M)  # once for both checks and every chunk
    for s in range(0, len(idx), CLEARANCE_CHUNK):
        chunk = idx[s:s + CLEARANCE_CHUNK]
        chunk = chunk[body_clear(grasps[chunk], T_world_cam, voxels)]
        if len(chunk):
            chunk = chunk[fingers_clear(grasps[chunk], voxels, config.preshape_margin_m)]
        yield from chunk


def depth_figures(depth_m: np.ndarray, frame: Frame) -> dict:
    """``{"glass_rmse_m": ...}`` of the planner's depth against the frame's ground truth (on the
    transparent mask); ``{}`` without ground truth (the real robot). The cloud's phantom fraction
    is added once the cloud is sampled."""
    if "depth_gt" not in frame.extras or "mask" not in frame.extras:
        return {}
    return {"glass_rmse_m": glass_rmse(depth_m, frame.extras["depth_gt"], frame.extras["mask"])}


class GraspPipeline:
    """Policy ``frame -> the best Grasp in the world frame, or None``.

    Args:
        config: depth source, planner and selection settings.
        reachable: optional ``world-frame Grasp -> bool`` test (a backend's ``reachable``).
        seed: base seed of the cloud sampling and the planner (call ``n`` uses ``seed + n``).
    """

    def __init__(self, config: PipelineConfig = PipelineConfig(), reachable=None, seed: int = 0):
        self.config = config
        self.depth_source = make_depth_source(config.depth, config.dfnet_weights, config.device)
        self.planner = make_planner(config.detector, config.detector_weights, config.device)
        self.reachable = reachable
        self.seed = int(seed)
        self.calls = 0
        self.last: dict = {}
        self.failed: list[np.ndarray] = []  # contact centres (world) of this experiment's failed grasps
        self.touches: list[np.ndarray] = []  # where a finger alone stopped an approach (world), this experiment

    def reseed(self, seed: int) -> None:
        """Start a new experiment: call ``n`` from now on samples with ``seed + n``, and no grasp
        has failed yet."""
        self.seed, self.calls = int(seed), 0
        self.failed, self.touches = [], []

    def report(self, grasp: Grasp, success: bool, touch_world=None) -> None:
        """Hear how an executed grasp (world frame) went (``grasping.trials.run_experiment`` calls
        it): a failed one's contact centre is avoided from now on when ``config.avoid_failed_m`` is
        set; ``touch_world`` (3,), where one finger stopped its approach
        (``GraspOutcome.details["touch_world"]``), corrects the depth when ``config.touch_max_m`` is set."""
        if not success:
            self.failed.append(grasp.tcp_pose()[:3, 3].copy())
        if touch_world is not None:
            self.touches.append(np.asarray(touch_world, dtype=np.float64).reshape(3))

    def grasps(self, frame: Frame) -> GraspGroup:
        """All planned grasps (camera frame, best first) for ``frame``; also fills ``last``
        (the depth, the workspace mask, the cloud and, in simulation, :func:`depth_figures`)."""
        seed = self.seed + self.calls
        self.calls += 1
        depth = self.depth_source(frame, seed)
        cfg = self.config
        if cfg.touch_max_m is not None and self.touches:
            depth = touch_corrected(depth, frame.depth_m, frame.K, frame.T_world_cam, self.touches,
                                    TouchConfig(max_shift_m=cfg.touch_max_m))
        mask = workspace_mask(depth, frame.K, frame.T_world_cam, cfg.workspace_min, cfg.workspace_max)
        self.last = {"depth_m": depth, "mask": mask, **depth_figures(depth, frame)}
        if mask.sum() < 32:
            return GraspGroup()
        cloud, index = depth_to_cloud(depth, frame.K, CloudConfig(num_points=cfg.num_points), seed=seed, mask=mask,
                                      return_indices=True)
        self.last["cloud"] = cloud
        if "depth_gt" in frame.extras:
            self.last["phantom_fraction"] = cloud_phantom_fraction(depth, frame.extras["depth_gt"], index)
            if "mask" in frame.extras:
                self.last["phantom_off_glass"] = cloud_phantom_fraction(
                    depth, frame.extras["depth_gt"], index, region=np.asarray(frame.extras["mask"]) == 0)
        if cfg.detector == "analytic":  # also try straight-down approaches (rims, necks)
            down_cam = np.asarray(frame.T_world_cam, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, -1.0])
            grasps = self.planner(cloud, seed=seed, down_cam=down_cam)
        else:
            grasps = self.planner(cloud, seed=seed)
        variants = []
        if cfg.top_down_variants and len(grasps):
            variants.append(top_down_variants(grasps, frame.T_world_cam))
        if cfg.ray_approach_max_deg is not None and len(grasps):
            variants.append(ray_variants(grasps))
        if variants:  # sorted even when every variant is empty, as before the ray option
            from grasping.grasp_collision import ModelFreeCollisionDetector

            turned = [v for v in variants if len(v)]
            collisions = ModelFreeCollisionDetector(cloud, 0.01) if turned else None
            for v in turned:
                grasps = grasps + collisions.filter(v)
            grasps = grasps.sort_by_score()
        return grasps

    def __call__(self, frame: Frame) -> Grasp | None:
        grasps = self.grasps(frame)
        self.last["num_grasps"] = len(grasps)
        self.last["grasps"] = grasps  # the ranked candidates (camera frame), for visual logs
        failed = np.array(self.failed).reshape(-1, 3)
        return select_grasp(grasps, frame.T_world_cam, self.config, self.reachable, self.last.get("cloud"), failed)
