"""From captures to the TransCG-layout dataset: poses, rendered ground truth, verification,
overlays, metadata; and, where the captures carry the simulator's truth, the pipeline's errors.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.collect.ground_truth import ObjectRenderer, overlay
from envs.collect.pipeline import (CollectConfig, annotate_objects, calibrate_tracker, calibrate_trajectory,
                                   capture_viewpoints, load_capture, object_poses, work_dir)
from transcg.collect import pose_error
from transcg.geometry import invert_pose
from transcg.layout import sample_dir
from transcg.layout_writer import DatasetWriter
from transcg.io import atomic_path, atomic_write_json, atomic_write_png
from transcg.verify import check_frame


def write_scene(rig, out, scene_id: int, scene_type: str, split: str, calibration: dict, trajectory: dict,
                annotations: dict, lookup, config: CollectConfig = CollectConfig(), progress: bool = True) -> dict:
    """Write every viewpoint of one collected scene in the TransCG layout under ``out``.

    Returns:
        The scene's figures (viewpoints, objects, dropout fraction), also kept in
        ``collection/scene{N}/summary.json``; where the captures carry the simulator's truth, each
        view's pose and depth errors are kept in ``collection/scene{N}/errors/{k}-{c}.npz``.
    """
    captures = [load_capture(out, scene_id, k) for k in range(rig.n_viewpoints)]
    poses = object_poses(captures, rig, calibration, trajectory, annotations)
    h, w = captures[0]["rgb1"].shape[:2]
    writer = DatasetWriter(out, image_size=(w, h), T_camera2_camera1=_camera_to_camera(calibration, rig))
    renderer = ObjectRenderer(lookup)
    folder = work_dir(out) / f"scene{scene_id}"
    valid = {c: [] for c in rig.cameras}
    for k in tqdm(range(rig.n_viewpoints), disable=not progress, desc=f"scene {scene_id} ground truth", unit="view"):
        for c in sorted(rig.cameras):
            cap = captures[k]
            est = {oid: p[0][k] for oid, p in poses[c].items() if p[0][k] is not None}
            done = (sample_dir(out, scene_id, k) / f"rgb{c}.png").exists()
            errors_path = folder / "errors" / f"{k}-{c}.npz"
            measure = f"true_depth{c}" in cap and not errors_path.exists()
            if not done or measure:
                gt = renderer.ground_truth(est, cap[f"depth{c}"], cap[f"K{c}"], config.occlusion_margin_m)
            if not done:
                writer.write_sample(scene_id, k, c, cap[f"rgb{c}"], cap[f"depth{c}"], gt.depth_m, gt.mask,
                                    gt.normals, est)
                atomic_write_png(folder / "overlay" / f"{k}-{c}.png", overlay(cap[f"rgb{c}"], gt.mask))
            if measure:
                _save_errors(errors_path, cap, c, k, est, poses[c], gt, rig)
            if check_frame(cap[f"rgb{c}"], config.verify).valid and len(est) == len(poses[c]):
                valid[c].append(k)
    writer.write_scene_metadata(scene_id, scene_type, split, sorted(rig.marker_ids.values()), valid)
    n_reads = len(captures) * len(rig.marker_ids)
    n_tracked = sum(len(cap["tracked_ids"]) for cap in captures)
    summary = {"scene": scene_id, "viewpoints": len(captures), "objects": len(rig.marker_ids),
               "marker_readings": n_reads, "markers_tracked": n_tracked,
               "dropout_fraction": 1.0 - n_tracked / n_reads if n_reads else 0.0}
    atomic_write_json(folder / "summary.json", summary)
    return summary


def _camera_to_camera(calibration: dict, rig):
    """``T_camera2_camera1`` from the tracker calibration, or None for a one-camera rig: the layout
    keeps ``pose/`` in the D435's frame and derives the L515's with it (docs/dataset.md#object-poses)."""
    if not {1, 2} <= set(rig.cameras):
        return None
    return calibration[2].T_cam_tracker @ invert_pose(calibration[1].T_cam_tracker)


def _save_errors(path: Path, cap: dict, c: int, k: int, est: dict, poses: dict, gt, rig) -> None:
    """One view's errors: per object (mm, degrees, recovered, camera) and |depth error| (m) on the
    simulator's object mask."""
    truth = dict(zip(cap[f"true_ids{c}"].tolist(), cap[f"true_poses{c}"]))
    marker_of = {o: m for m, o in rig.marker_ids.items()}
    rows = [(*pose_error(T, truth[oid], rig.object_symmetry(marker_of[oid])), float(poses[oid][1][k]), c)
            for oid, T in est.items()]
    mask = cap[f"true_mask{c}"] & (gt.depth_m > 0) & (cap[f"true_depth{c}"] > 0)
    depth = np.abs(gt.depth_m[mask] - cap[f"true_depth{c}"][mask]).astype(np.float32)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, pose=np.array(rows, dtype=np.float64).reshape(-1, 4), depth_m=depth)


def collect_scene(rig, out, scene_id: int, scene_type: str, split: str, lookup,
                  config: CollectConfig = CollectConfig(), progress: bool = True) -> dict:
    """All stages for one scene (the calibrations and annotations are shared by every scene)."""
    calibration = calibrate_tracker(rig, out, config, progress)
    trajectory = calibrate_trajectory(rig, out, progress)
    annotations = annotate_objects(rig, calibration, out, config, progress)
    capture_viewpoints(rig, out, scene_id, progress)
    return write_scene(rig, out, scene_id, scene_type, split, calibration, trajectory, annotations, lookup,
                       config, progress)


def summarise(out, true_cam_tracker: dict | None = None) -> dict:
    """The run's figures over every collected scene (the JSON line of docs/architecture.md#conventions).

    Args:
        true_cam_tracker: ``{camera: T_cam_tracker}`` of the simulator, for the calibration error.
    """
    work = work_dir(out)
    scenes = sorted(work.glob("scene*/summary.json"), key=lambda p: int(p.parent.name[5:]))
    summaries = [json.loads(p.read_text()) for p in scenes]
    calib = json.loads((work / "tracker_calibration.json").read_text())
    result = {"scenes": len(summaries), "viewpoints": sum(s["viewpoints"] for s in summaries),
              "dropout_fraction": 1.0 - sum(s["markers_tracked"] for s in summaries) / max(
                  1, sum(s["marker_readings"] for s in summaries)),
              "calib_residual_mm_median": max(d["residual_mm_median"] for d in calib.values()),
              "calib_residual_deg_median": max(d["residual_deg_median"] for d in calib.values()),
              "board_poses": min(d["board_poses"] for d in calib.values())}
    error_files = [f for p in scenes for f in sorted((p.parent / "errors").glob("*.npz"))]
    if error_files:
        loaded = [np.load(f) for f in error_files]
        pe = np.concatenate([f["pose"] for f in loaded])
        de = np.concatenate([f["depth_m"] for f in loaded])
        rec = pe[:, 2] > 0
        result.update({"pose_err_mm_median": float(np.median(pe[:, 0])),
                       "pose_err_deg_median": float(np.median(pe[:, 1])),
                       "pose_err_mm_p90": float(np.percentile(pe[:, 0], 90)),
                       "pose_err_deg_p90": float(np.percentile(pe[:, 1], 90)),
                       "poses": int(len(pe)), "recovered_poses": int(rec.sum()),
                       "recovered_err_mm_median": float(np.median(pe[rec, 0])) if rec.any() else None,
                       "recovered_err_deg_median": float(np.median(pe[rec, 1])) if rec.any() else None,
                       "gt_depth_err_mm_median": 1000.0 * float(np.median(de)) if de.size else None,
                       "gt_depth_err_mm_p90": 1000.0 * float(np.percentile(de, 90)) if de.size else None})
    if true_cam_tracker:
        errs = [pose_error(np.array(calib[str(c)]["T_cam_tracker"]), T) for c, T in true_cam_tracker.items()]
        result["calib_err_mm"] = max(e[0] for e in errs)
        result["calib_err_deg"] = max(e[1] for e in errs)
    return result


def finalize(out, perspective_num: int, image_size) -> dict:
    """Write the dataset's root ``metadata.json`` from the scenes written so far."""
    return DatasetWriter(Path(out), image_size=image_size).finalize(perspective_num=perspective_num)
