"""A tiny collection on the simulated rig: the dataset reader accepts it, poses and ground truth are
within bounds of the simulator's truth, dropped poses are recovered, and a rerun resumes."""

import json

import numpy as np
import pytest

pytest.importorskip("mitsuba")


def _config(viewpoints, **rig):
    from envs.collect.pipeline import CollectConfig
    from envs.collect.sim import SimCollectionConfig
    from sim.collect.rig import SimRigConfig

    rig = {"image_size": (160, 90), "calibration_size": (640, 360), "raw_depth": "holes", "board_poses": 12, **rig}
    return SimCollectionConfig(viewpoints=viewpoints, rig=SimRigConfig(**rig),
                               pipeline=CollectConfig(annotation_views=2))


def test_tiny_sim_collection_is_a_readable_dataset_within_bounds(tmp_path, one_torch_thread):
    from envs.collect.pipeline import work_dir
    from envs.collect.sim import collect_sim
    from transcg.layout import read_sample, sample_index

    out = tmp_path / "collect"
    config = _config(4, tracker_dropout=0.3)  # enough dropouts that some poses are recovered
    stats = collect_sim(out, config, progress=False)
    index = sample_index(out, "train")
    assert len(index) == stats["viewpoints"] * 2 == 8  # 4 viewpoints × 2 cameras, all valid
    sample = read_sample(out, *index[0][:3])
    assert sample.mask.any() and sample.poses and sample.depth_gt_m[sample.mask].min() > 0.2
    # pose/ is in the D435's frame; the L515's poses follow from the calibrated camera-to-camera transform
    scene_id, pid = index[0][:2]
    l515 = read_sample(out, scene_id, pid, 2)
    d435 = read_sample(out, scene_id, pid, 1)
    assert l515.poses.keys() == d435.poses.keys()
    offsets = [np.linalg.norm(l515.poses[k][:3, 3] - d435.poses[k][:3, 3]) for k in d435.poses]
    assert all(0.01 < d < 0.5 for d in offsets), offsets  # two cameras apart, not the same frame
    assert stats["recovered_poses"] > 0 and stats["dropout_fraction"] > 0
    # bounds at this size (640×360 calibration, 12 board poses): the goals are 3 mm / 1 deg / 5 mm
    assert stats["pose_err_mm_median"] < 4.0 and stats["pose_err_deg_median"] < 1.0
    assert stats["recovered_err_mm_median"] < 5.0
    assert stats["gt_depth_err_mm_median"] < 5.0
    assert stats["calib_err_mm"] < 3.0 and stats["calib_err_deg"] < 0.5
    assert (work_dir(out) / "scene1" / "overlay" / "0-1.png").exists()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    again = collect_sim(out, config, progress=False)  # resumes: nothing to redo, same figures
    assert again == pytest.approx(stats) and {p: p.stat().st_mtime_ns for p in out.rglob("*.png")} == before
    with pytest.raises(ValueError, match="other settings"):
        collect_sim(out, _config(5), progress=False)
    annotations = json.loads((work_dir(out) / "annotations.json").read_text())
    assert all(a["iou_final"] >= a["iou_initial"] for a in annotations.values())


@pytest.mark.slow
def test_tiny_preset_with_the_sensor_models(tmp_path, one_torch_thread):
    from envs.collect.sim import collect_sim, preset

    stats = collect_sim(tmp_path / "collect", preset("tiny"), progress=False)
    assert stats["pose_err_mm_median"] < 3.0 and stats["pose_err_deg_median"] < 1.0
    assert stats["gt_depth_err_mm_median"] < 5.0
    assert stats["calib_err_mm"] < 2.0 and stats["calib_err_deg"] < 0.3
    assert np.isfinite(stats["dropout_fraction"])


def test_ray_cast_ground_truth_matches_the_mitsuba_ground_truth():
    from sim.objects import targets
    from sim.render import RenderConfig, Renderer
    from sim.render.raycast import raycast_ground_truth
    from sim.scene import PlacedObject, Scene, fixed_view
    from transcg.geometry import D435, invert_pose, make_pose

    spec = targets()[3]
    T_world_obj = make_pose(np.eye(3), [0.02, 0.01, 0.0])
    scene = Scene(-1, "isolated", "train", (PlacedObject(spec.id, T_world_obj, 1),))
    T_world_cam, K = fixed_view(30, 45, 0.5), D435.scaled_K(160, 90)
    truth = Renderer(RenderConfig(quality="preview")).render_ground_truth(scene, T_world_cam, K, (160, 90))
    depth, ids, normals = raycast_ground_truth({spec.id: spec.mesh()}, {spec.id: invert_pose(T_world_cam) @ T_world_obj},
                                               K, (160, 90))
    hit = depth > 0
    assert truth.mask.sum() > 50 and (hit != truth.mask).sum() <= 2  # same silhouette up to edge pixels
    both = hit & truth.mask
    assert np.abs(depth[both] - truth.depth_m[both]).max() < 1e-4
    assert np.all(ids[hit] == spec.id) and np.all(ids[~hit] == -1)
    assert np.mean(np.sum(normals[both] * truth.normals_cam[both], axis=-1)) > 0.9999
