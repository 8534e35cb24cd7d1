"""A TransCG-layout dataset as a Rerun recording: each sample a step, the objects' meshes at their poses.

``record_dataset(root, path)`` logs every valid sample (``scripts/view_dataset.py`` is its command
line) with the trials' layout (``envs/rerun_log.py``), one root per camera (``d435``, ``l515``), in
that camera's frame (the dataset stores poses ``T_cam_obj``, not a world frame): the pinhole with
the intrinsics, RGB, raw and ground-truth depth (their point clouds in 3D), the transparent mask,
the simulator's failure labels (``depth{c}-fail.png``) where present, and each object's mesh at its
pose, so that the ground-truth cloud and the meshes lie on each other when the poses are right.
Meshes come from ``<root>/models/objects.json`` (the simulator's export) or files named
``<id>.*`` / ``<id:03d>_*.*`` in ``<root>/models``; an object without one is drawn as its axes.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from envs import rerun_log as rl
from transcg.geometry import CAMERAS
from transcg.layout import DatasetFormatError, read_intrinsics, read_metadata, read_sample, read_scene_metadata

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb")


def mesh_files(root) -> dict[int, Path]:
    """``{object_id: mesh file}`` of a dataset's ``models/`` folder (empty without one)."""
    models = Path(root) / "models"
    if not models.is_dir():
        return {}
    found = {}
    index = models / "objects.json"
    if index.is_file():
        for entry in json.loads(index.read_text()):
            if entry.get("mesh") and (models / entry["mesh"]).is_file():
                found[int(entry["id"])] = models / entry["mesh"]
    for f in sorted(models.iterdir()):
        head = f.stem.split("_")[0]
        if f.suffix.lower() in MESH_SUFFIXES and head.isdigit():
            found.setdefault(int(head), f)
    return found


def _load_mesh(path: Path):
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _failure_labels(root, scene_id: int, pid: int, camera: int) -> np.ndarray | None:
    path = Path(root) / f"scene{scene_id}" / str(pid) / f"depth{camera}-fail.png"
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None


def record_dataset(root, path, scenes=None, cameras=(1, 2), max_views: int | None = None) -> dict:
    """Write the recording of ``root``'s samples to ``path``.

    Args:
        root: a TransCG-layout dataset. path: the ``.rrd`` file.
        scenes: scene ids to record (default: every scene of the metadata).
        cameras: 1 (D435) and/or 2 (L515). max_views: at most this many views per scene and camera.
    Returns:
        ``{"samples": n, "scenes": [...], "meshes": m}`` (what was logged).
    """
    meta = read_metadata(root)
    ids = sorted(set(meta["train"]) | set(meta["test"])) if scenes is None else [int(s) for s in scenes]
    meshes, cache, count = mesh_files(root), {}, 0
    shown = {c: set() for c in cameras}  # the objects drawn for each camera's previous view
    with rl.Recording(path) as rec:
        for c in cameras:
            rec.add_root(CAMERAS[c].name.lower(), depth="gt")
            rec.log(f"{CAMERAS[c].name.lower()}/world", rec.rr.ViewCoordinates.RDF, static=True)  # the camera frame
            rl.log_label_classes(rec, CAMERAS[c].name.lower())
        for scene_id in ids:
            scene = read_scene_metadata(root, scene_id)
            for c in cameras:
                views = scene[f"{CAMERAS[c].name}_valid_perspective_list"][:max_views]
                for pid in views:
                    count += 1
                    rec.at(sample=count, scene=scene_id, view=int(pid))
                    shown[c] = _log_sample(rec, root, scene_id, int(pid), c, meshes, cache, shown[c])
    return {"samples": count, "scenes": ids, "meshes": len(cache)}


def _log_sample(rec, root, scene_id: int, pid: int, camera: int, meshes: dict, cache: dict, shown: set) -> set:
    """One view of one camera; returns the object ids drawn."""
    name = CAMERAS[camera].name.lower()
    try:
        s = read_sample(root, scene_id, pid, camera, with_normals=False, with_poses=True)
    except DatasetFormatError as err:  # e.g. an older dataset without the L515's pose transform
        s = read_sample(root, scene_id, pid, camera, with_normals=False, with_poses=False)
        rec.log(f"{name}/notes", rec.rr.TextLog(f"scene {scene_id} view {pid}: no object poses: {err}", level="WARN"))
    h, w = s.depth_m.shape
    rl.log_camera(rec, name, read_intrinsics(root, camera), np.eye(4), (w, h))
    rl.log_rgb(rec, name, s.rgb)
    rl.log_depth(rec, name, "raw", s.depth_m)
    rl.log_depth(rec, name, "gt", s.depth_gt_m)
    rl.log_labels(rec, name, s.mask, _failure_labels(root, scene_id, pid, camera))
    for gone in sorted(shown - set(s.poses)):  # objects of the previous view that this one has not
        rl.clear_object(rec, name, gone)
    for object_id, T_cam_obj in sorted(s.poses.items()):
        if object_id in meshes and object_id not in shown:  # once while it stays in view
            if object_id not in cache:
                cache[object_id] = _load_mesh(meshes[object_id])
            rl.log_object_mesh(rec, name, object_id, meshes[object_id].stem, *cache[object_id])
        rl.log_object_pose(rec, name, object_id, T_cam_obj, axes_m=0.03)
    return set(s.poses)
