"""Cross-CPU reference arrays of the generator's micro dataset, and how far a fresh run is from them.

The generator's bytes are the same for the same seed on one machine, but not across CPUs: Mitsuba's
LLVM JIT (Dr.Jit), Embree, Open Image Denoise, numpy's SIMD loops, OpenBLAS and OpenCV pick kernels
for the host CPU, so a Xeon with AVX-512 rounds differently from an AVX2-only AMD EPYC
(docs/cpu.md#the-generator-on-every-cpu).
Instead of pinned digests, :func:`record_reference` stores the micro dataset's arrays in a small
compressed ``.npz`` (``tests/data/micro_reference.npz``) and :func:`spread` measures a fresh run
against it: RGB PSNR, depth differences, mask IoU, failure-label agreement, pose differences. The
tolerances live in the test, each beside the spread measured between two CPUs.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from sim.generate.presets import GeneratorConfig
from transcg.geometry import rotation_angles, vector_angles
from transcg.io import atomic_path
from transcg.layout import read_metadata, read_sample

#: The test suite's micro dataset (tests/test_generate.py): 2 scenes × 2 viewpoints × 2 cameras at
#: 96×54, preview quality; about 2 minutes of one core.
REFERENCE_CONFIG = GeneratorConfig(scenes=2, perspectives=2, image_size=(96, 54), ir_size=(160, 90),
                                   quality="preview", chunk=1, seed=5)

CAMERAS = (1, 2)
_FORMAT = 1


def _fail_labels(root: Path, scene_id: int, pid: int, camera: int) -> np.ndarray:
    import cv2

    path = root / f"scene{scene_id}" / str(pid) / f"depth{camera}-fail.png"
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None:
        raise FileNotFoundError(f"cannot read failure labels {path}")
    return labels


def _scene_arrays(root: Path, scene_id: int) -> dict[str, np.ndarray]:
    scene = json.loads((root / f"scene{scene_id}" / "scene.json").read_text())
    objects = sorted(scene["objects"], key=lambda o: o["instance"])
    return {
        f"s{scene_id}/object_ids": np.array([o["instance"] for o in objects], np.int64),
        f"s{scene_id}/T_world_obj": np.array([o["T_world_obj"] for o in objects], np.float64).reshape(-1, 4, 4),
        f"s{scene_id}/trajectory": np.load(root / f"scene{scene_id}" / "trajectory.npy", allow_pickle=False),
    }


def _pose_arrays(root: Path, scene_id: int, pid: int) -> dict[str, np.ndarray]:
    """The viewpoint's ``pose/{id}.npy`` files as written (read raw: the reader's frame convention
    is not what this compares)."""
    files = sorted((root / f"scene{scene_id}" / str(pid) / "pose").glob("*.npy"), key=lambda f: int(f.stem))
    key = f"s{scene_id}/p{pid}"
    return {
        f"{key}/pose_ids": np.array([int(f.stem) for f in files], np.int64),
        f"{key}/T_cam_obj": np.array([np.load(f, allow_pickle=False) for f in files], np.float64).reshape(-1, 4, 4),
    }


def _sample_arrays(root: Path, scene_id: int, pid: int, camera: int) -> dict[str, np.ndarray]:
    s = read_sample(root, scene_id, pid, camera, with_poses=False)
    key = f"s{scene_id}/p{pid}/c{camera}"
    return {
        f"{key}/rgb": s.rgb,
        f"{key}/depth_m": s.depth_m.astype(np.float32),
        f"{key}/depth_gt_m": s.depth_gt_m.astype(np.float32),
        f"{key}/mask": s.mask,
        f"{key}/normals": s.normals.astype(np.float32),
        f"{key}/fail": _fail_labels(root, scene_id, pid, camera),
    }


def reference_arrays(root) -> dict[str, np.ndarray]:
    """Every array of a generated dataset that the cross-CPU check compares, by name.

    Names are ``s{scene}/p{viewpoint}/c{camera}/{what}`` for a sample (``rgb`` uint8 H×W×3,
    ``depth_m``/``depth_gt_m`` float32 H×W metres, ``mask`` bool H×W, ``normals`` float32 H×W×3,
    ``fail`` uint8 H×W failure codes, ``pose_ids`` int64 (n,), ``T_cam_obj`` float64 (n, 4, 4) m)
    and ``s{scene}/{what}`` for a scene (``object_ids``, ``T_world_obj`` (n, 4, 4) m,
    ``trajectory`` (views, 4, 4) m).
    """
    root = Path(root)
    meta = read_metadata(root)
    arrays: dict[str, np.ndarray] = {}
    for scene_id in sorted(meta["train"] + meta["test"]):
        arrays.update(_scene_arrays(root, scene_id))
        for pid in range(meta["perspective_num"]):
            arrays.update(_pose_arrays(root, scene_id, pid))
            for camera in CAMERAS:
                arrays.update(_sample_arrays(root, scene_id, pid, camera))
    return arrays


def save_reference(path, arrays: dict[str, np.ndarray], config: GeneratorConfig) -> Path:
    """Write ``arrays`` and the config that made them to a compressed ``.npz``, atomically."""
    header = json.dumps({"format": _FORMAT, "config": config.to_dict()}, sort_keys=True)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, __header__=np.array(header), **arrays)
    return Path(path)


def load_reference(path) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, header)`` of a file written by :func:`save_reference`; ValueError if it is not one."""
    with np.load(path, allow_pickle=False) as data:
        if "__header__" not in data.files:
            raise ValueError(f"{path}: not a reference file of sim.generate.reference (no header)")
        header = json.loads(str(data["__header__"]))
        arrays = {k: data[k] for k in data.files if k != "__header__"}
    if header.get("format") != _FORMAT:
        raise ValueError(f"{path}: reference format {header.get('format')!r}, expected {_FORMAT}")
    return arrays, header


def generate_arrays(config: GeneratorConfig = REFERENCE_CONFIG, workers: int = 1) -> dict[str, np.ndarray]:
    """Generate ``config``'s dataset in a temporary folder and return its :func:`reference_arrays`."""
    from sim.generate.runner import generate

    with tempfile.TemporaryDirectory(prefix="transcg-reference-") as tmp:
        generate(tmp, config, workers=workers, progress=False)
        return reference_arrays(tmp)


def record_reference(path, config: GeneratorConfig = REFERENCE_CONFIG, workers: int = 1) -> Path:
    """Generate ``config``'s dataset and save its arrays to ``path`` (.npz, about 0.2 MB)."""
    return save_reference(path, generate_arrays(config, workers), config)


def reference_config(header: dict) -> GeneratorConfig:
    """The generator configuration a reference file was recorded with."""
    return GeneratorConfig.from_dict(header["config"])


def _psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def _depth_spread(a: np.ndarray, b: np.ndarray, near_m: float) -> tuple[float, float]:
    """(99th percentile of |a−b| over pixels valid in both, fraction of pixels farther apart than
    ``near_m`` or valid in only one). The percentile, not the maximum: a silhouette pixel whose ray
    grazes an edge can hit the surface behind on another CPU, centimetres away; the fraction counts
    such pixels."""
    both = (a > 0) & (b > 0)
    p99 = float(np.percentile(np.abs(a[both] - b[both]), 99)) if both.any() else 0.0
    differ = ((a > 0) != (b > 0)) | (both & (np.abs(a - b) > near_m))
    return p99, float(differ.mean())


def _pose_spread(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
    """(max translation difference m, max rotation difference deg) of matching (n, 4, 4) poses."""
    if Ta.size == 0:
        return 0.0, 0.0
    t = float(np.abs(Ta[:, :3, 3] - Tb[:, :3, 3]).max())
    return t, float(np.degrees(rotation_angles(Ta[:, :3, :3], Tb[:, :3, :3])).max())


def _check_same_keys(fresh: dict, reference: dict) -> None:
    if set(fresh) != set(reference):
        missing, extra = sorted(set(reference) - set(fresh)), sorted(set(fresh) - set(reference))
        raise ValueError(f"the arrays do not match the reference: missing {missing[:5]}, unexpected {extra[:5]}")
    for k in ("object_ids", "pose_ids"):
        for name in (n for n in reference if n.endswith(k)):
            if not np.array_equal(fresh[name], reference[name]):
                raise ValueError(f"{name}: {fresh[name].tolist()} against the reference's {reference[name].tolist()}")


def spread(fresh: dict[str, np.ndarray], reference: dict[str, np.ndarray], near_m: float = 0.001) -> dict[str, float]:
    """How far ``fresh`` is from ``reference`` (both from :func:`reference_arrays`), worst sample.

    Returns floats: ``rgb_psnr_db`` (lowest over samples, inf if identical), ``depth_gt_p99_m`` (99th percentile of |Δ| m over pixels valid in both),
    ``depth_gt_frac`` (fraction of pixels > ``near_m`` apart, or valid in only one),
    ``{d435,l515}_p99_m`` / ``_frac`` (the same for the raw depth), ``mask_iou`` (lowest),
    ``normals_p99_deg`` (99th percentile of the angle between normals), ``{d435,l515}_label_agreement`` (lowest fraction of
    equal failure codes), ``pose_t_m`` / ``pose_r_deg`` (T_cam_obj), ``layout_t_m`` / ``layout_r_deg``
    (T_world_obj), ``trajectory_t_m``. Raises ValueError if the two do not hold the same samples
    and objects.
    """
    _check_same_keys(fresh, reference)
    out: dict[str, list[float]] = {}

    def add(name, value):
        out.setdefault(name, []).append(value)

    for key in sorted(k[: -len("/rgb")] for k in reference if k.endswith("/rgb")):
        f = {w: fresh[f"{key}/{w}"] for w in ("rgb", "depth_m", "depth_gt_m", "mask", "normals", "fail")}
        r = {w: reference[f"{key}/{w}"] for w in f}
        sensor = "d435" if key.endswith("c1") else "l515"
        add("rgb_psnr_db", _psnr_db(f["rgb"], r["rgb"]))
        gt_p99, gt_frac = _depth_spread(f["depth_gt_m"], r["depth_gt_m"], near_m)
        add("depth_gt_p99_m", gt_p99)
        add("depth_gt_frac", gt_frac)
        raw_p99, raw_frac = _depth_spread(f["depth_m"], r["depth_m"], near_m)
        add(f"{sensor}_p99_m", raw_p99)
        add(f"{sensor}_frac", raw_frac)
        add("mask_iou", _iou(f["mask"], r["mask"]))
        add("normals_p99_deg", float(np.percentile(np.degrees(vector_angles(f["normals"], r["normals"])), 99)))
        add(f"{sensor}_label_agreement", float((f["fail"] == r["fail"]).mean()))
    for view in sorted(k[: -len("/T_cam_obj")] for k in reference if k.endswith("/T_cam_obj")):
        t, rot = _pose_spread(fresh[f"{view}/T_cam_obj"], reference[f"{view}/T_cam_obj"])
        add("pose_t_m", t)
        add("pose_r_deg", rot)
    for scene in sorted(k[: -len("/T_world_obj")] for k in reference if k.endswith("/T_world_obj")):
        t, rot = _pose_spread(fresh[f"{scene}/T_world_obj"], reference[f"{scene}/T_world_obj"])
        add("layout_t_m", t)
        add("layout_r_deg", rot)
        add("trajectory_t_m", float(np.abs(fresh[f"{scene}/trajectory"] - reference[f"{scene}/trajectory"]).max()))
    lowest = {"rgb_psnr_db", "mask_iou", "d435_label_agreement", "l515_label_agreement"}
    return {k: (min(v) if k in lowest else max(v)) for k, v in out.items()}
