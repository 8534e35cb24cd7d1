"""The official TransCG dataset layout: its paths and constants, the reader and validation.

The writer is :mod:`transcg.layout_writer`, which builds on this module (imports go one way).

Layout (docs/architecture.md#dataset-layout)::

    <root>/metadata.json            {total_scenes, perspective_num, train, test, train_samples, test_samples}
    <root>/camera_intrinsics/1-camIntrinsics-D435.npy, 2-camIntrinsics-L515.npy   (3×3, 1280×720 frame)
    <root>/scene{N}/metadata.json   {type, split, model_list, D435_valid_perspective_list, ...}
    <root>/scene{N}/{pid}/rgb{c}.png depth{c}.png depth{c}-gt.png depth{c}-gt-mask.png depth{c}-gt-sn.png
    <root>/scene{N}/{pid}/pose/{object_id}.npy      (4×4 T_d435_obj: the D435's frame, for both cameras)
    <root>/T_camera2_camera1.npy    (4×4 T_l515_d435: D435-frame points to the L515's frame)

c = 1 is the D435 (depth PNG = metres × 1000), c = 2 the L515 (× 4000). The official loader reads
the intrinsics as ``camIntrinsics-D435.npy``, the released dataset names them with a numeric
prefix: the writer writes both names and the reader accepts either. Both hold the intrinsics of
the 1280×720 frame, as in the real dataset (the official loader scales them by image_size /
(1280, 720)), whatever size the images are written at; our writer also keeps the intrinsics of
the written size as ``{c}-camIntrinsics-{name}-{W}x{H}.npy``. The metadata carries one key the real
dataset lacks, ``image_size`` (the width and height of the written images); readers of the real
dataset ignore it and our reader assumes 1280×720 when it is absent.

One frame for ``pose/`` (docs/dataset.md#object-poses): as in the official collector, a
viewpoint's poses are stored once, in the D435's frame (:data:`POSE_CAMERA`), and the L515's are
``T_camera2_camera1 @ T_d435_obj`` with the rig's camera-to-camera transform kept at the root.
:func:`read_sample` returns the poses in the frame of the camera asked for.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from transcg.geometry import CAMERAS, TRANSCG_IMAGE_SIZE, scale_intrinsics
from transcg.io import atomic_save_npy

SCENE_TYPES = ("isolated", "cluttered")
#: The frame the official intrinsics files describe: the official loader scales them by
#: image_size / (1280, 720), whatever size the images on disk have.
OFFICIAL_INTRINSICS_SIZE = TRANSCG_IMAGE_SIZE
SPLITS = ("train", "test")
#: Plausible median of valid depth, metres; a PNG outside it was written with the wrong scale.
PLAUSIBLE_MEDIAN_DEPTH_M = (0.05, 10.0)
#: TransCG's depth range, metres (valid ground truth and DFNet's loss: transcg/training_data.py's
#: depth_min/depth_max); most valid pixels of a table scene lie inside it.
DATASET_DEPTH_RANGE_M = (0.3, 1.5)
#: The camera whose frame ``pose/{object_id}.npy`` is in: the D435, as in the official collector
#: (its L515 renderer maps each pose with ``T_camera2_camera1``; docs/dataset.md#object-poses).
POSE_CAMERA = 1
#: The released dataset's name for the rig's camera-to-camera transform (at the dataset root):
#: ``T_camera2_camera1`` maps points in the D435 (camera 1) frame to the L515 (camera 2) frame.
CAMERA_TRANSFORM_FILE = "T_camera2_camera1.npy"


class DatasetFormatError(ValueError):
    """A file of a TransCG-layout dataset is missing, malformed or in the wrong units."""


def intrinsics_paths(root: Path, camera: int) -> list[Path]:
    """Both official names of a camera's intrinsics file (released dataset first, official loader
    second); they hold the intrinsics of the 1280×720 frame (:data:`OFFICIAL_INTRINSICS_SIZE`)."""
    name = CAMERAS[camera].name
    folder = Path(root) / "camera_intrinsics"
    return [folder / f"{camera}-camIntrinsics-{name}.npy", folder / f"camIntrinsics-{name}.npy"]


def sized_intrinsics_path(root: Path, camera: int, image_size: tuple[int, int]) -> Path:
    """Our own name for the intrinsics of the images as written, e.g. ``1-camIntrinsics-D435-320x180.npy``."""
    w, h = image_size
    return Path(root) / "camera_intrinsics" / f"{camera}-camIntrinsics-{CAMERAS[camera].name}-{int(w)}x{int(h)}.npy"


def sample_dir(root: Path, scene_id: int, perspective_id: int) -> Path:
    """The folder of one viewpoint: ``<root>/scene{N}/{pid}``."""
    return Path(root) / f"scene{scene_id}" / str(perspective_id)


def check_camera_number(camera: int) -> None:
    """Raise ValueError unless ``camera`` is a TransCG camera number (1 = D435, 2 = L515)."""
    if camera not in CAMERAS:
        raise ValueError(f"camera must be 1 (D435) or 2 (L515), got {camera!r}")


def camera_transform_path(root) -> Path:
    """Where the rig's camera-to-camera transform is kept: ``<root>/T_camera2_camera1.npy``."""
    return Path(root) / CAMERA_TRANSFORM_FILE


def _rigid_problem(T: np.ndarray) -> str | None:
    """Why ``T`` is not a 4×4 rigid transform (metres), or None if it is one."""
    if T.shape != (4, 4) or not np.issubdtype(T.dtype, np.number) or not np.all(np.isfinite(T)):
        return f"expected a finite 4×4 matrix, got shape {T.shape} dtype {T.dtype}"
    R = T[:3, :3].astype(np.float64)
    # 1e-6: a calibrated rotation saved in float32 is still a rotation
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0 or \
            not np.allclose(T[3], [0, 0, 0, 1]):
        return "expected a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)"
    return None


def write_camera_transform(root, T_camera2_camera1: np.ndarray) -> Path:
    """Write the rig's ``T_camera2_camera1`` (4×4, metres; D435-frame points to the L515's frame)."""
    T = np.asarray(T_camera2_camera1, dtype=np.float64)
    problem = _rigid_problem(T)
    if problem:
        raise ValueError(f"T_camera2_camera1: {problem}")
    return atomic_save_npy(camera_transform_path(root), T)


def read_camera_transform(root) -> np.ndarray:
    """The rig's ``T_camera2_camera1`` (4×4 float64), which turns the stored D435-frame poses into
    the L515's; raises :class:`DatasetFormatError` naming the file when it is missing or malformed."""
    path = camera_transform_path(root)
    if not path.exists():
        raise DatasetFormatError(
            f"missing {path}: pose/ holds the D435's poses and the L515's are derived with it; a dataset "
            "written before it existed stored the poses in another frame (docs/dataset.md#object-poses)")
    try:
        T = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise DatasetFormatError(f"{path} is not a readable .npy matrix: {err}") from None
    problem = _rigid_problem(T)
    if problem:
        raise DatasetFormatError(f"{path}: {problem}")
    return T.astype(np.float64)


def poses_in_camera(poses_d435: dict, camera: int, T_camera2_camera1: np.ndarray | None) -> dict:
    """Object poses stored in the D435 frame (``pose/``) in camera ``camera``'s frame:
    ``T_cam_obj = T_camera2_camera1 @ T_d435_obj`` for the L515, unchanged for the D435."""
    check_camera_number(camera)
    if camera == POSE_CAMERA:
        return dict(poses_d435)
    if T_camera2_camera1 is None:
        raise ValueError("the L515's poses need T_camera2_camera1")
    return {k: T_camera2_camera1 @ T for k, T in poses_d435.items()}


def decode_normals(encoded: np.ndarray) -> np.ndarray:
    """Inverse of :func:`transcg.layout_writer.encode_normals`: uint8 H×W×3 to float32 normals in [-1, 1]."""
    return encoded.astype(np.float32) / 255.0 * 2.0 - 1.0


def _load_json(path: Path) -> dict:
    if not path.exists():
        raise DatasetFormatError(f"missing file {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetFormatError(f"{path} is not valid JSON: {e}") from None


def read_metadata(root) -> dict:
    """Read and check the root ``metadata.json``."""
    path = Path(root) / "metadata.json"
    meta = _load_json(path)
    for key in ("total_scenes", "perspective_num", "train", "test", "train_samples", "test_samples"):
        if key not in meta:
            raise DatasetFormatError(f"{path} lacks the key {key!r}")
    return meta


def read_scene_metadata(root, scene_id: int) -> dict:
    """Read and check ``scene{N}/metadata.json``."""
    path = Path(root) / f"scene{scene_id}" / "metadata.json"
    meta = _load_json(path)
    if meta.get("type") not in SCENE_TYPES or meta.get("split") not in SPLITS:
        raise DatasetFormatError(f"{path}: expected type in {SCENE_TYPES} and split in {SPLITS}, "
                                 f"got {meta.get('type')!r}, {meta.get('split')!r}")
    for cam in CAMERAS.values():
        if f"{cam.name}_valid_perspective_list" not in meta:
            raise DatasetFormatError(f"{path} lacks {cam.name}_valid_perspective_list")
    return meta


def _load_K(path: Path) -> np.ndarray:
    try:
        K = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise DatasetFormatError(f"{path} is not a readable .npy matrix: {err}") from None
    if K.shape != (3, 3) or not np.issubdtype(K.dtype, np.number) or not np.all(np.isfinite(K)):
        raise DatasetFormatError(f"{path}: expected a finite 3×3 matrix, got shape {K.shape} dtype {K.dtype}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetFormatError(f"{path}: fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
    return K.astype(np.float64)


def _centre_offset(K: np.ndarray, size: tuple[int, int]) -> float:
    """How far the principal point is from the centre of a ``size`` frame, in frame widths/heights."""
    return abs(K[0, 2] / size[0] - 0.5) + abs(K[1, 2] / size[1] - 0.5)


def read_intrinsics(root, camera: int) -> np.ndarray:
    """The 3×3 intrinsics of a camera for the images as stored (:func:`native_image_size`).

    Our writer's file for that size is read when present (and checked against the official
    file); otherwise the official file, which holds the 1280×720 frame, is scaled to the stored
    size. An official file written by an older version of our writer holds the stored size
    instead; its principal point tells the two apart (it is near the centre of the frame it
    belongs to). Raises DatasetFormatError, naming the files, when they are missing, malformed or
    disagree with each other or with ``metadata.json``.
    """
    check_camera_number(camera)
    root = Path(root)
    native = native_image_size(root) if (root / "metadata.json").exists() else OFFICIAL_INTRINSICS_SIZE
    official = next((p for p in intrinsics_paths(root, camera) if p.exists()), None)
    sized = sized_intrinsics_path(root, camera, native)
    K_off = None if official is None else _load_K(official)
    if sized.exists():
        K = _load_K(sized)
        if K_off is not None and not np.allclose(scale_intrinsics(K_off, OFFICIAL_INTRINSICS_SIZE, native), K,
                                                 rtol=1e-4, atol=1e-3):
            raise DatasetFormatError(f"{official} (the 1280×720 frame) and {sized} ({native[0]}×{native[1]}) "
                                     "describe different cameras; rewrite the intrinsics")
        return K
    if K_off is None:
        raise DatasetFormatError(f"missing intrinsics for camera {camera}: none of "
                                 f"{[*intrinsics_paths(root, camera), sized]}")
    if native == OFFICIAL_INTRINSICS_SIZE or (_centre_offset(K_off, OFFICIAL_INTRINSICS_SIZE)
                                              <= _centre_offset(K_off, native)):
        return scale_intrinsics(K_off, OFFICIAL_INTRINSICS_SIZE, native)
    others = [p.name for p in (root / "camera_intrinsics").glob(f"{camera}-camIntrinsics-*x*.npy")]
    if others:
        raise DatasetFormatError(f"{root}/metadata.json says the images are {native[0]}×{native[1]}, but the "
                                 f"intrinsics files are for {others}")
    return K_off  # an older writer's official file: it belongs to the stored size


def _read_png(path: Path, dtype, channels: int) -> np.ndarray:
    if not path.exists():
        raise DatasetFormatError(f"missing file {path}")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetFormatError(f"{path} is not a readable PNG")
    if image.dtype != dtype:
        raise DatasetFormatError(f"{path}: expected {np.dtype(dtype).name} pixels, got {image.dtype}")
    if channels == 3:
        if image.ndim != 3 or image.shape[2] < 3:
            raise DatasetFormatError(f"{path}: expected 3 channels, got shape {image.shape}")
        return cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2RGB)
    if image.ndim == 3:  # a mask saved as RGB by another tool: take one channel
        image = image[:, :, 0]
    return image


def _fraction_in_range(depth_m: np.ndarray) -> float:
    lo, hi = DATASET_DEPTH_RANGE_M
    return float(np.mean((depth_m >= lo) & (depth_m <= hi))) if depth_m.size else 0.0


def decode_depth(raw: np.ndarray, camera: int, path: Path, check_scale: bool = True) -> np.ndarray:
    """uint16 PNG units to float32 metres, checking that the values look like the camera's scale.

    Raises DatasetFormatError, naming the file, when the median valid depth is outside
    :data:`PLAUSIBLE_MEDIAN_DEPTH_M`, or when the other camera's scale (D435 ×1000, L515 ×4000)
    puts clearly more of the valid pixels inside the dataset's depth range
    (:data:`DATASET_DEPTH_RANGE_M`): at least half of them and twice as many as this camera's scale.
    """
    scale = CAMERAS[camera].depth_scale
    depth = raw.astype(np.float32) / scale
    valid = depth[depth > 0]
    if not (check_scale and valid.size):
        return depth
    median = float(np.median(valid))
    lo, hi = PLAUSIBLE_MEDIAN_DEPTH_M
    own = _fraction_in_range(valid)
    for other, cam in CAMERAS.items():
        if other == camera:
            continue
        as_other = valid * (scale / cam.depth_scale)
        alt = _fraction_in_range(as_other)
        if alt >= 0.5 and alt >= 2 * own:
            raise DatasetFormatError(
                f"{path}: camera {camera} ({CAMERAS[camera].name}) PNGs store metres × {scale:g}, which puts "
                f"{own:.0%} of the valid pixels (median {median:.3f} m) inside the dataset's "
                f"{DATASET_DEPTH_RANGE_M[0]}-{DATASET_DEPTH_RANGE_M[1]} m; read at the {cam.name}'s × "
                f"{cam.depth_scale:g} it would be {alt:.0%} (median {float(np.median(as_other)):.3f} m): the PNG "
                f"was written with the {cam.name}'s scale")
    if not lo <= median <= hi:
        raise DatasetFormatError(
            f"{path}: median depth {median:.3f} m is implausible for camera {camera}, whose PNGs "
            f"store metres × {scale:g}; was it written with another scale?")
    return depth


@dataclass(frozen=True)
class Sample:
    """One camera's view as stored on disk, in memory units (RGB uint8, depth float32 metres)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    depth_gt_m: np.ndarray
    mask: np.ndarray
    normals: np.ndarray
    poses: dict


def read_pose_files(folder: Path) -> dict:
    """``{object_id: 4×4 T_d435_obj}`` from a viewpoint folder's ``pose/`` (empty without one)."""
    poses = {}
    if (folder / "pose").is_dir():
        for f in sorted((folder / "pose").glob("*.npy")):
            T = np.load(f, allow_pickle=False)
            if T.shape != (4, 4):
                raise DatasetFormatError(f"{f}: expected a 4×4 pose, got shape {T.shape}")
            poses[int(f.stem)] = T
    return poses


def read_sample(root, scene_id: int, perspective_id: int, camera: int, with_normals: bool = True,
                with_poses: bool = True) -> Sample:
    """Read one sample; raises :class:`DatasetFormatError` naming the file for any problem.

    ``poses`` are ``T_cam_obj`` in camera ``camera``'s frame: the stored D435-frame poses, mapped
    with :func:`read_camera_transform` for the L515 (docs/dataset.md#object-poses).
    """
    check_camera_number(camera)
    folder = sample_dir(Path(root), scene_id, perspective_id)
    c = camera
    rgb = _read_png(folder / f"rgb{c}.png", np.uint8, 3)
    depth = decode_depth(_read_png(folder / f"depth{c}.png", np.uint16, 1), camera, folder / f"depth{c}.png")
    gt_path = folder / f"depth{c}-gt.png"
    depth_gt = decode_depth(_read_png(gt_path, np.uint16, 1), camera, gt_path)
    mask = _read_png(folder / f"depth{c}-gt-mask.png", np.uint8, 1) > 0
    for name, arr in (("depth", depth), ("depth-gt", depth_gt), ("mask", mask)):
        if arr.shape != rgb.shape[:2]:
            raise DatasetFormatError(f"{folder}: {name} is {arr.shape} but rgb is {rgb.shape[:2]}")
    normals = None
    if with_normals:
        normals = decode_normals(_read_png(folder / f"depth{c}-gt-sn.png", np.uint8, 3))
    poses = read_pose_files(folder) if with_poses else {}
    if poses and camera != POSE_CAMERA:
        poses = poses_in_camera(poses, camera, read_camera_transform(root))
    return Sample(rgb, depth, depth_gt, mask, normals, poses)


def sample_index(root, split: str, cameras=(1, 2), scene_types=None) -> list[tuple[int, int, int, str]]:
    """List the valid samples of a split as ``(scene_id, perspective_id, camera, scene_type)``.

    The order is the official loader's (scene by scene, D435 perspectives then L515). With both
    cameras and every scene type, the count is checked against ``metadata.json`` as the official
    loader does.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    for c in cameras:
        check_camera_number(c)
    meta = read_metadata(root)
    index = []
    for scene_id in meta[split]:
        scene = read_scene_metadata(root, scene_id)
        if scene["split"] != split:
            raise DatasetFormatError(f"scene{scene_id} is listed under {split!r} but its metadata says {scene['split']!r}")
        if scene_types is not None and scene["type"] not in scene_types:
            continue
        for c in sorted(cameras):
            for pid in scene[f"{CAMERAS[c].name}_valid_perspective_list"]:
                index.append((int(scene_id), int(pid), c, scene["type"]))
    if set(cameras) == set(CAMERAS) and scene_types is None and len(index) != meta[f"{split}_samples"]:
        raise DatasetFormatError(f"{root}/metadata.json says {meta[f'{split}_samples']} {split} samples, "
                                 f"the scene metadata lists {len(index)}")
    return index


def native_image_size(root) -> tuple[int, int]:
    """The (width, height) the stored intrinsics belong to (1280×720 for the real dataset)."""
    size = read_metadata(root).get("image_size", TRANSCG_IMAGE_SIZE)
    return int(size[0]), int(size[1])
