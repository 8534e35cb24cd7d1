"""One frame for ``pose/`` (docs/dataset.md#object-poses): stored in the D435's frame, the L515's
derived with ``T_camera2_camera1``; each camera's poses put the meshes on that camera's masks; a
resumed run writes the same pose bytes; datasets of the old rule are found and migrated."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from sim.generate import GeneratorConfig, generate
from sim.generate.migrate import main as migrate_main
from sim.generate.migrate import migrate_poses
from sim.generate.runner import MANIFEST, OldPoseFrameError, sample_paths
from sim.generate.worker import camera_pose, object_poses, scene_json_path, trajectory_path
from sim.scene import Scene
from transcg.geometry import make_pose
from transcg.layout import CAMERA_TRANSFORM_FILE, DatasetFormatError, read_intrinsics, read_sample, sample_dir
from transcg.layout_writer import DatasetWriter
from transcg.verify import PoseFrameConfig, check_pose_frames, load_target_vertices, mask_agreement

#: The smallest generated dataset that has an isolated and a cluttered scene (one viewpoint each).
POSE_MICRO = GeneratorConfig(scenes=2, perspectives=1, image_size=(96, 54), ir_size=(160, 90), quality="preview",
                             chunk=1, seed=5)
W, H = 32, 24


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("pose_micro")
    generate(root, POSE_MICRO, workers=1, progress=False)
    return root


def _agreement(root, camera: int, poses_from: int | None = None) -> float:
    """Fraction of the target objects' vertices on camera ``camera``'s masks, over every viewpoint,
    with the poses ``read_sample`` gives camera ``poses_from`` (default: the same camera)."""
    vertices, K = load_target_vertices(root), read_intrinsics(root, camera)
    agreeing = counted = 0
    for scene_id in (1, 2):
        sample = read_sample(root, scene_id, 0, camera, with_normals=False)
        if poses_from is not None:
            sample = dataclasses.replace(sample, poses=read_sample(root, scene_id, 0, poses_from).poses)
        a, n = mask_agreement(sample, K, vertices, PoseFrameConfig())
        agreeing, counted = agreeing + a, counted + n
    assert counted > 1000, "the viewpoints see the target objects"
    return agreeing / counted


def test_each_camera_s_poses_put_the_meshes_on_its_own_masks(dataset):
    for camera in (1, 2):
        assert _agreement(dataset, camera) >= 0.95
    # the old rule: the pose files held the L515's poses (its sample was written last) and were read
    # as the D435's; a resumed run that redid the D435 only left the D435's, read as the L515's
    assert _agreement(dataset, 1, poses_from=2) < 0.8
    assert _agreement(dataset, 2, poses_from=1) < 0.8


def test_pose_files_are_the_d435_s_and_the_l515_s_follow_from_the_rig(dataset):
    T21 = np.load(dataset / CAMERA_TRANSFORM_FILE)
    np.testing.assert_allclose(T21[:3, 3], [-0.07, 0.0, 0.0], atol=1e-12)  # the L515 sits 7 cm to the right
    scene = Scene.from_json(scene_json_path(dataset, 2))
    trajectory = np.load(trajectory_path(dataset, 2))
    for camera in (1, 2):
        truth = object_poses(scene, camera_pose(trajectory[0], camera))
        poses = read_sample(dataset, 2, 0, camera).poses
        assert poses.keys() == truth.keys()
        for k, T in poses.items():
            np.testing.assert_allclose(T, truth[k], atol=1e-12)


def _pose_bytes(root, scene_id=2, pid=0) -> dict:
    return {p.name: p.read_bytes() for p in sorted((sample_dir(root, scene_id, pid) / "pose").glob("*.npy"))}


def test_a_resumed_run_writes_the_same_pose_bytes(dataset, tmp_path):
    """As after kill -9 in the middle of a sample, then the same command again: the D435's sample of
    scene 1 had written some of its pose files (not its RGB), the L515's of scene 2 had not finished.
    Under the old rule the redone D435 put its own poses over the L515's, and the redone L515 its own."""
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    before = {p.relative_to(root): p.read_bytes() for s in (1, 2) for p in sample_paths(root, s, 0)}
    (sample_dir(root, 1, 0) / "rgb1.png").unlink()
    next(iter((sample_dir(root, 1, 0) / "pose").glob("*.npy"))).unlink()
    (sample_dir(root, 2, 0) / "rgb2.png").unlink()
    assert generate(root, POSE_MICRO, workers=1, progress=False)["samples"] == 2
    after = {p.relative_to(root): p.read_bytes() for s in (1, 2) for p in sample_paths(root, s, 0)}
    assert after == before


def _write_old_rule(root) -> None:
    """Turn a dataset into what the old generator wrote in an uninterrupted run: the L515's poses
    in pose/ (the same numbers the old code computed), no camera transform, no manifest marker."""
    for scene_id in (1, 2):
        scene = Scene.from_json(scene_json_path(root, scene_id))
        T_world_d435 = np.load(trajectory_path(root, scene_id))[0]
        for k, T in object_poses(scene, camera_pose(T_world_d435, 2)).items():
            np.save(sample_dir(root, scene_id, 0) / "pose" / f"{k}.npy", T)
    (root / CAMERA_TRANSFORM_FILE).unlink()
    manifest = json.loads((root / MANIFEST).read_text())
    del manifest["pose_frame"]
    (root / MANIFEST).write_text(json.dumps(manifest, indent=2))


def test_the_old_rule_is_found_and_migrated_to_the_same_bytes(dataset, tmp_path):
    root = tmp_path / "old"
    shutil.copytree(dataset, root)
    _write_old_rule(root)
    report = check_pose_frames(root)
    assert not report.ok and report.agreement[1] < 0.8
    assert any("camera 1 (D435)" in p and "not in its frame" in p for p in report.problems)
    assert any("camera 2" in p and CAMERA_TRANSFORM_FILE in p for p in report.problems)
    with pytest.raises(OldPoseFrameError, match="sim.generate.migrate") as refused:
        generate(root, POSE_MICRO, workers=1, progress=False)
    assert isinstance(refused.value, ValueError), "scripts print it as one error: line (transcg.cli)"

    result = migrate_poses(root)
    assert result["scenes"] == 2 and min(result["check"].values()) >= 0.95
    assert check_pose_frames(root).ok
    for scene_id in (1, 2):
        assert _pose_bytes(root, scene_id) == _pose_bytes(dataset, scene_id)
    for name in (CAMERA_TRANSFORM_FILE, MANIFEST):
        assert (root / name).read_bytes() == (dataset / name).read_bytes()
    assert generate(root, POSE_MICRO, workers=1, progress=False)["samples"] == 0  # resumes again
    assert migrate_poses(root)["pose_files"] == result["pose_files"]  # running it twice is harmless


def test_migrate_command_reports_a_folder_that_is_no_dataset_in_one_line(tmp_path):
    with pytest.raises(SystemExit, match=r"^error: .*generation.json missing"):
        migrate_main([str(tmp_path)])


# ---- the layout alone, no generator ---------------------------------------------------------------

def _views(rng):
    depth = rng.uniform(0.5, 1.2, (H, W)).astype(np.float32)
    normals = np.zeros((H, W, 3))
    normals[..., 2] = -1
    return np.zeros((H, W, 3), np.uint8), depth, depth, np.zeros((H, W), bool), normals


def test_the_writer_stores_the_d435_s_poses_and_the_reader_maps_them_for_the_l515(tmp_path):
    T21 = make_pose(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0.02, -0.01, 0.005])
    T_d435_obj = make_pose(np.eye(3), [0.05, 0.02, 0.8])
    writer = DatasetWriter(tmp_path, image_size=(W, H), T_camera2_camera1=T21)
    rng = np.random.default_rng(0)
    writer.write_sample(1, 0, 1, *_views(rng), poses={7: T_d435_obj})
    writer.write_sample(1, 0, 2, *_views(rng), poses={7: np.eye(4)})  # an L515 pose: not stored
    np.testing.assert_array_equal(np.load(tmp_path / "scene1" / "0" / "pose" / "7.npy"), T_d435_obj)
    np.testing.assert_array_equal(read_sample(tmp_path, 1, 0, 1).poses[7], T_d435_obj)
    np.testing.assert_allclose(read_sample(tmp_path, 1, 0, 2).poses[7], T21 @ T_d435_obj, atol=1e-15)
    np.save(tmp_path / CAMERA_TRANSFORM_FILE, np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(DatasetFormatError, match=f"{CAMERA_TRANSFORM_FILE}: expected a rigid transform"):
        read_sample(tmp_path, 1, 0, 2)
    (tmp_path / CAMERA_TRANSFORM_FILE).unlink()
    with pytest.raises(DatasetFormatError, match=f"missing .*{CAMERA_TRANSFORM_FILE}"):
        read_sample(tmp_path, 1, 0, 2)
    assert read_sample(tmp_path, 1, 0, 2, with_poses=False).poses == {}
    with pytest.raises(ValueError, match="T_camera2_camera1: expected a finite 4×4"):
        DatasetWriter(tmp_path, image_size=(W, H), T_camera2_camera1=np.eye(3))
