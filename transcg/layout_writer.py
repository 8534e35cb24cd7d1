"""The writer of the official TransCG dataset layout: :class:`DatasetWriter` and the PNG encodings.

The files, their names and units are those of :mod:`transcg.layout` (its docstring and
docs/architecture.md#dataset-layout), which also reads them back; this module only writes them, and
every file atomically. Depth PNGs hold metres × the camera's scale (D435 × 1000, L515 × 4000);
normals are stored as uint8 (n + 1) / 2 · 255; object poses go to ``pose/`` in the D435's frame
(:data:`transcg.layout.POSE_CAMERA`, docs/dataset.md#object-poses).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from transcg.geometry import CAMERAS, TRANSCG_IMAGE_SIZE, check_shape, scale_intrinsics
from transcg.io import atomic_save_npy, atomic_write_json, atomic_write_png
from transcg.layout import (OFFICIAL_INTRINSICS_SIZE, POSE_CAMERA, SCENE_TYPES, SPLITS, DatasetFormatError,
                            check_camera_number, intrinsics_paths, read_scene_metadata, sample_dir,
                            sized_intrinsics_path, write_camera_transform)


def encode_depth(depth_m: np.ndarray, camera: int, what: str = "depth") -> np.ndarray:
    """Metres (float) to the camera's uint16 PNG units; raises on NaN, negative or unrepresentable values."""
    depth_m = np.asarray(depth_m)
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise TypeError(f"{what} must be float metres, got dtype {depth_m.dtype}")
    if not np.isfinite(depth_m).all():
        raise ValueError(f"{what} contains NaN or inf; use 0 for missing depth")
    scale = CAMERAS[camera].depth_scale
    limit = np.iinfo(np.uint16).max / scale
    if depth_m.min(initial=0.0) < 0 or depth_m.max(initial=0.0) > limit:
        raise ValueError(
            f"{what} must lie in [0, {limit:.2f}] m for camera {camera} (scale ×{scale:g}); "
            f"got [{depth_m.min():.3f}, {depth_m.max():.3f}]"
        )
    return np.round(depth_m * scale).astype(np.uint16)


def encode_normals(normals: np.ndarray) -> np.ndarray:
    """Unit normals (H×W×3, camera frame) to the dataset's uint8 (n + 1) / 2 · 255 encoding."""
    return np.round((np.clip(normals, -1.0, 1.0) + 1.0) * 0.5 * 255.0).astype(np.uint8)



class DatasetWriter:
    """Writes a dataset in the official TransCG layout; every file is written atomically.

    Args:
        root: dataset folder (created if needed).
        intrinsics: 3×3 matrix per camera number for images of ``image_size``; by default the
            TransCG intrinsics at 1280×720 scaled to ``image_size``. They are written under our
            own name (:func:`transcg.layout.sized_intrinsics_path`) and, rescaled to the 1280×720
            frame, under the official names, which is what code written for the real dataset expects.
        image_size: (width, height) of every image written.
        T_camera2_camera1: the rig's 4×4 camera-to-camera transform (D435-frame points to the
            L515's frame, metres), written to :func:`transcg.layout.camera_transform_path`; a
            dataset with L515 samples needs it for the L515's poses (``pose/`` holds the D435's).
    """

    def __init__(self, root, intrinsics: dict[int, np.ndarray] | None = None,
                 image_size: tuple[int, int] = TRANSCG_IMAGE_SIZE, T_camera2_camera1: np.ndarray | None = None):
        self.root = Path(root)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if intrinsics is None:
            intrinsics = {c: cam.scaled_K(*self.image_size) for c, cam in CAMERAS.items()}
        self.intrinsics = {c: np.asarray(K, dtype=np.float64) for c, K in intrinsics.items()}
        self.root.mkdir(parents=True, exist_ok=True)
        for camera, K in self.intrinsics.items():
            check_camera_number(camera)
            check_shape(K, (3, 3), f"intrinsics[{camera}]")
            if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
                raise ValueError(f"intrinsics[{camera}] must be finite with fx, fy > 0, got {K.tolist()}")
            # the official names hold the same field of view in the 1280×720 frame; ours the written size
            full = scale_intrinsics(K, self.image_size, OFFICIAL_INTRINSICS_SIZE)
            for path in intrinsics_paths(self.root, camera):
                atomic_save_npy(path, full)
            atomic_save_npy(sized_intrinsics_path(self.root, camera, self.image_size), K)
        if T_camera2_camera1 is not None:
            write_camera_transform(self.root, T_camera2_camera1)

    def write_sample(self, scene_id: int, perspective_id: int, camera: int, rgb, depth_m, depth_gt_m,
                     mask, normals, poses: dict[int, np.ndarray], extra_png: dict | None = None) -> Path:
        """Write one camera's images of one viewpoint (the files: :mod:`transcg.layout`).

        Args:
            rgb: H×W×3 uint8 RGB.  depth_m, depth_gt_m: H×W float metres, 0 = missing.
            mask: H×W bool transparent-object mask.  normals: H×W×3 unit normals, camera frame.
            poses: object id → 4×4 ``T_cam_obj`` in this camera's frame. They are stored with the
                D435's sample only (``pose/`` is in its frame, :data:`POSE_CAMERA`); an L515 call's
                poses are checked for shape and not stored, since :func:`transcg.layout.read_sample`
                derives the L515's from the D435's with ``T_camera2_camera1``. So the files do not depend on
                which camera was written last, or on a resumed run redoing one camera only.
            extra_png: file stem → uint8/uint16 image.

        Returns:
            The sample folder. The RGB image is written last, so a sample is complete once it exists.
        """
        check_camera_number(camera)
        w, h = self.image_size
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8:
            raise TypeError(f"rgb must be uint8, got {rgb.dtype}")
        check_shape(rgb, (h, w, 3), "rgb")
        for name, arr in (("depth_m", depth_m), ("depth_gt_m", depth_gt_m), ("mask", mask)):
            check_shape(np.asarray(arr), (h, w), name)
        check_shape(np.asarray(normals), (h, w, 3), "normals")
        out = sample_dir(self.root, scene_id, perspective_id)
        c = camera
        atomic_write_png(out / f"depth{c}.png", encode_depth(depth_m, camera, "depth_m"))
        atomic_write_png(out / f"depth{c}-gt.png", encode_depth(depth_gt_m, camera, "depth_gt_m"))
        atomic_write_png(out / f"depth{c}-gt-mask.png", np.asarray(mask, dtype=bool).astype(np.uint8) * 255)
        atomic_write_png(out / f"depth{c}-gt-sn.png", encode_normals(np.asarray(normals)))
        for object_id, T in poses.items():
            check_shape(np.asarray(T), (4, 4), f"poses[{object_id}]")
            if camera == POSE_CAMERA:
                atomic_save_npy(out / "pose" / f"{int(object_id)}.npy", np.asarray(T, dtype=np.float64))
        for stem, image in (extra_png or {}).items():
            atomic_write_png(out / f"{stem}.png", image)
        atomic_write_png(out / f"rgb{c}.png", rgb)
        return out

    def write_scene_metadata(self, scene_id: int, scene_type: str, split: str, model_list,
                             valid: dict[int, list[int]]) -> Path:
        """Write ``scene{N}/metadata.json`` with the valid perspective lists of both cameras."""
        if scene_type not in SCENE_TYPES:
            raise ValueError(f"scene_type must be one of {SCENE_TYPES}, got {scene_type!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        meta = {"type": scene_type, "split": split, "model_list": [int(m) for m in model_list]}
        for camera, cam in CAMERAS.items():
            pids = sorted(int(p) for p in valid.get(camera, []))
            meta[f"{cam.name}_valid_perspective_list"] = pids
            meta[f"{cam.name}_valid_perspective_num"] = len(pids)
        return atomic_write_json(Path(self.root) / f"scene{scene_id}" / "metadata.json", meta)

    def finalize(self, perspective_num: int | None = None) -> dict:
        """Write the root ``metadata.json`` from the scene metadata files present; returns it.

        Raises:
            DatasetFormatError: scene numbers have gaps (the official loader needs 1…N).
        """
        ids = sorted(int(p.name[5:]) for p in self.root.glob("scene*") if (p / "metadata.json").exists())
        if ids != list(range(1, len(ids) + 1)):
            raise DatasetFormatError(f"{self.root}: scenes must be numbered 1…N without gaps, found {ids}")
        meta = {"total_scenes": len(ids), "train": [], "test": [], "train_samples": 0, "test_samples": 0,
                "image_size": list(self.image_size)}
        max_pid = -1
        for scene_id in ids:
            scene = read_scene_metadata(self.root, scene_id)
            meta[scene["split"]].append(scene_id)
            for cam in CAMERAS.values():
                pids = scene[f"{cam.name}_valid_perspective_list"]
                meta[f"{scene['split']}_samples"] += len(pids)
                max_pid = max([max_pid, *pids])
        meta["perspective_num"] = int(perspective_num if perspective_num is not None else max_pid + 1)
        atomic_write_json(self.root / "metadata.json", meta)
        return meta
