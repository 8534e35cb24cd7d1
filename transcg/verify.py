"""Data verification: the paper's frame checks, and a check that the object poses fit the masks.

As in the paper's collection pipeline, a frame is blurry when the variance of its Laplacian is low
(little high-frequency content) and badly exposed when too much of its grey-level histogram sits
in the darkest or brightest bins. :func:`check_pose_frames` projects each target object's mesh
with its pose into each camera and counts how much of it lands on that camera's mask, which finds
datasets whose poses are in another camera's frame (docs/dataset.md#object-poses).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from transcg.geometry import CAMERAS, check_shape, project, scale_intrinsics, transform_points
from transcg.layout import (OFFICIAL_INTRINSICS_SIZE, DatasetFormatError, native_image_size, read_intrinsics,
                            read_sample, sized_intrinsics_path)


@dataclass(frozen=True)
class VerifyConfig:
    """Thresholds of the frame checks.

    Attributes:
        min_laplacian_var: frames whose Laplacian variance (grey levels², on the 0–255 scale) is
            below this are blurry.
        dark_level, bright_level: grey levels at or below / at or above which a pixel is clipped.
        max_clipped_fraction: a frame with more than this fraction of dark or of bright pixels is
            badly exposed.
    """

    min_laplacian_var: float = 30.0
    dark_level: int = 8
    bright_level: int = 247
    max_clipped_fraction: float = 0.4

    def __post_init__(self):
        if not 0 <= self.dark_level < self.bright_level <= 255:
            raise ValueError("VerifyConfig needs 0 <= dark_level < bright_level <= 255")
        if not 0 < self.max_clipped_fraction <= 1:
            raise ValueError("VerifyConfig.max_clipped_fraction must be in (0, 1]")


@dataclass(frozen=True)
class FrameCheck:
    """The figures of one frame and the verdict."""

    laplacian_var: float
    dark_fraction: float
    bright_fraction: float
    blurry: bool
    badly_exposed: bool

    @property
    def valid(self) -> bool:
        return not (self.blurry or self.badly_exposed)


def check_frame(rgb: np.ndarray, config: VerifyConfig = VerifyConfig()) -> FrameCheck:
    """Check one H×W×3 uint8 RGB frame for blur (Laplacian variance) and exposure (histogram)."""
    rgb = np.asarray(rgb)
    check_shape(rgb, (None, None, 3), "rgb")
    if rgb.dtype != np.uint8:
        raise TypeError(f"rgb must be uint8, got {rgb.dtype}")
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    lap_var = float(cv2.Laplacian(grey, cv2.CV_64F).var())
    hist = cv2.calcHist([grey], [0], None, [256], [0, 256]).ravel() / grey.size
    dark = float(hist[: config.dark_level + 1].sum())
    bright = float(hist[config.bright_level:].sum())
    return FrameCheck(lap_var, dark, bright, lap_var < config.min_laplacian_var,
                      max(dark, bright) > config.max_clipped_fraction)


# --- object poses against the masks ---------------------------------------------------------------
@dataclass(frozen=True)
class PoseFrameConfig:
    """How :func:`check_pose_frames` checks that each pose puts its mesh on its mask.

    Attributes:
        dilate_px: the mask is dilated by this many pixels (edge pixels, rounding of the projection).
        occlusion_margin_m: a vertex this far behind the ground-truth surface at its pixel is hidden
            by a nearer object and counts as agreeing.
        min_agreement: the fraction of projected vertices that must agree, per camera.
        samples_per_camera: how many samples (with a target object in view) each camera checks.
    """

    dilate_px: int = 2
    occlusion_margin_m: float = 0.01
    min_agreement: float = 0.9
    samples_per_camera: int = 4

    def __post_init__(self):
        if self.dilate_px < 0 or self.samples_per_camera < 1:
            raise ValueError("PoseFrameConfig needs dilate_px >= 0 and samples_per_camera >= 1")
        if not 0 < self.min_agreement <= 1 or self.occlusion_margin_m < 0:
            raise ValueError("PoseFrameConfig needs 0 < min_agreement <= 1 and occlusion_margin_m >= 0")


@dataclass(frozen=True)
class PoseFrameReport:
    """Per camera: the fraction of target-object vertices that land on the mask (or behind a
    nearer surface), the number of vertices counted, and the problems found (empty when sound)."""

    agreement: dict
    vertices: dict
    problems: tuple

    @property
    def ok(self) -> bool:
        return not self.problems


def _obj_vertices(path) -> np.ndarray:
    """The ``v x y z`` lines of a Wavefront OBJ file as N×3 float64 (object frame, metres)."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    if not rows:
        raise DatasetFormatError(f"{path}: no vertices ('v x y z' lines)")
    return np.asarray(rows, dtype=np.float64)


def load_target_vertices(root) -> dict:
    """``{object_id: N×3 vertices}`` of the target objects (those the transparent-object mask
    covers) from ``<root>/models/objects.json`` and its OBJ meshes, as the generator exports them."""
    folder = Path(root) / "models"
    index = folder / "objects.json"
    if not index.exists():
        raise DatasetFormatError(f"missing {index}: the pose check needs the object meshes")
    try:
        records = json.loads(index.read_text())
    except json.JSONDecodeError as err:
        raise DatasetFormatError(f"{index} is not valid JSON: {err}") from None
    out = {}
    for r in records:
        if r.get("kind") != "target":
            continue
        if not str(r.get("mesh", "")).endswith(".obj"):
            raise DatasetFormatError(f"{index}: object {r.get('id')} has mesh {r.get('mesh')!r}; the check reads OBJ")
        out[int(r["id"])] = _obj_vertices(folder / r["mesh"])
    return out


def mask_agreement(sample, K: np.ndarray, vertices: dict, config: PoseFrameConfig = PoseFrameConfig()):
    """``(agreeing, counted)`` vertices of the sample's target objects projected with its poses.

    A vertex in front of the camera and inside the image agrees when its pixel is on the dilated
    ``sample.mask`` or the ground-truth surface there is nearer than the vertex by more than
    ``config.occlusion_margin_m`` (hidden by another object). ``K``: 3×3 intrinsics of the
    sample's image size; ``vertices``: :func:`load_target_vertices`.
    """
    h, w = sample.mask.shape
    size = 2 * config.dilate_px + 1
    mask = cv2.dilate(sample.mask.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    agreeing = counted = 0
    for object_id, T in sample.poses.items():
        if object_id not in vertices:
            continue
        p = transform_points(np.asarray(T, dtype=np.float64), vertices[object_id])
        p = p[p[:, 2] > 1e-3]
        u, v = np.round(project(p, K)).astype(np.int64).T if len(p) else (np.zeros(0, int),) * 2
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        u, v, z = u[inside], v[inside], p[inside, 2]
        hidden = (sample.depth_gt_m[v, u] > 0) & (z > sample.depth_gt_m[v, u] + config.occlusion_margin_m)
        agreeing += int(np.count_nonzero(mask[v, u] | hidden))
        counted += len(z)
    return agreeing, counted


def _viewpoints(root: Path, camera: int):
    """(scene, perspective) of every complete sample of ``camera``, in scene then perspective order."""
    for scene in sorted((p for p in root.glob("scene*") if p.name[5:].isdigit()), key=lambda p: int(p.name[5:])):
        for view in sorted((p for p in scene.iterdir() if p.name.isdigit()), key=lambda p: int(p.name)):
            if (view / f"rgb{camera}.png").exists() and (view / "pose").is_dir():
                yield int(scene.name[5:]), int(view.name)


def _intrinsics_for(root: Path, camera: int, size: tuple[int, int]) -> np.ndarray:
    """The intrinsics of ``camera`` for images of ``size``, also in a dataset still being written
    (no ``metadata.json`` yet to say the stored size)."""
    sized = sized_intrinsics_path(root, camera, size)
    if sized.exists():
        return np.load(sized, allow_pickle=False).astype(np.float64)
    native = native_image_size(root) if (root / "metadata.json").exists() else OFFICIAL_INTRINSICS_SIZE
    return scale_intrinsics(read_intrinsics(root, camera), native, size)


def check_pose_frames(root, config: PoseFrameConfig = PoseFrameConfig()) -> PoseFrameReport:
    """Check that every camera's poses put the object meshes on that camera's masks.

    A dataset written before ``pose/`` had one frame (the D435's, docs/dataset.md#object-poses)
    fails: its pose files were in the frame of whichever camera was written last, so with the
    D435's intrinsics about a fifth of the vertices land on the mask, and it has no
    ``T_camera2_camera1.npy``. Reads ``config.samples_per_camera`` samples per camera.
    """
    root = Path(root)
    vertices = load_target_vertices(root)
    agreement, counts, problems = {}, {}, []
    for camera in CAMERAS:
        agreeing = counted = used = 0
        try:
            for scene_id, pid in _viewpoints(root, camera):
                sample = read_sample(root, scene_id, pid, camera, with_normals=False)
                K = _intrinsics_for(root, camera, sample.mask.shape[::-1])
                a, n = mask_agreement(sample, K, vertices, config)
                agreeing, counted, used = agreeing + a, counted + n, used + (n > 0)
                if used == config.samples_per_camera:
                    break
        except DatasetFormatError as err:
            problems.append(f"camera {camera}: {err}")
            continue
        counts[camera] = counted
        agreement[camera] = agreeing / counted if counted else float("nan")
        if counted and agreement[camera] < config.min_agreement:
            problems.append(f"camera {camera} ({CAMERAS[camera].name}): {agreement[camera]:.0%} of the target "
                            f"objects' vertices land on its masks (need {config.min_agreement:.0%}): the poses "
                            "are not in its frame; see docs/dataset.md#object-poses")
    return PoseFrameReport(agreement, counts, tuple(problems))
