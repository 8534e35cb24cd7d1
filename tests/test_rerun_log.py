"""Visual logs in Rerun (envs/rerun_log.py, envs/rerun_trials.py): recordings are read back with
Rerun's own reader (``rerun.chunk.RrdReader``) and checked entity by entity: the paths, the number of
rows per attempt, and one value of each kind (a depth pixel, the intrinsics, a grasp box, a link
pose, the outcome, the contact force). Without the ``viz`` extra the Rerun tests skip, and ``--rerun``
fails with the install line."""

from __future__ import annotations

import sys
from collections import defaultdict
from types import SimpleNamespace

import numpy as np
import pytest

from envs import rerun_log as rl
from grasping.device_protocols import Frame
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp, GraspGroup
from grasping.robot_model import forward_kinematics
from grasping.trials import AttemptResult, run_experiment
from script_loader import load_script

Q_HOME = np.array([0.1, -1.2, 1.0, -1.4, -1.5, 0.3])
K = np.array([[300.0, 0, 31.5], [0, 300.0, 23.5], [0, 0, 1]])


def read_rrd(path) -> dict[str, list[dict]]:
    """Every non-static row of a recording, by entity path: ``{entity: [{column: value}, ...]}`` in
    the order they were logged (by row id: chunks come in no set order), read with Rerun's own reader."""
    from rerun.chunk import RrdReader

    rows = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("rerun.controls.RowId", "log_time", "motion_s")]
        ids = batch.column("rerun.controls.RowId")
        for i in range(batch.num_rows):
            rows[chunk.entity_path].append((ids[i].as_py(), {n: batch.column(n)[i].as_py() for n in names}))
    return {entity: [row for _, row in sorted(found, key=lambda r: r[0])] for entity, found in rows.items()}


def test_link_frames_end_at_the_flange_of_the_forward_kinematics():
    frames = rl.link_frames(Q_HOME)
    assert frames.shape == (7, 4, 4)
    np.testing.assert_allclose(frames[0], np.eye(4))
    np.testing.assert_allclose(frames[-1], forward_kinematics(Q_HOME), atol=1e-12)


def test_gripper_boxes_follow_the_planners_gripper_model():
    g = Grasp(np.eye(4), width_m=0.06, depth_m=0.02, height_m=0.02)
    centres, halves = rl.gripper_boxes(g)
    # fingers 6 cm long ending at the depth, 1 cm wide just outside the opening
    np.testing.assert_allclose(centres[:2], [[-0.01, 0.035, 0], [-0.01, -0.035, 0]], atol=1e-12)
    np.testing.assert_allclose(halves[:2], [[0.03, 0.005, 0.01]] * 2)
    np.testing.assert_allclose(centres[2], [-0.045, 0, 0], atol=1e-12)  # the palm behind them
    np.testing.assert_allclose(halves[2], [0.005, 0.04, 0.01])


def test_without_rerun_the_error_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError
    with pytest.raises(rl.MissingExtraError, match=r"pip install -e '\.\[viz\]'"):
        rl.Recording(tmp_path / "x.rrd")
    main = load_script("grasp_trials").main
    with pytest.raises(SystemExit) as exit_info:
        main(["--rerun", str(tmp_path / "x.rrd"), "--no-progress"])
    message = str(exit_info.value)
    assert message.startswith("error: ") and "pip install -e '.[viz]'" in message and "\n" not in message
    assert not (tmp_path / "x.rrd").exists()


# -- a scripted run through the recorder ------------------------------------------------------------
class FakeArm:
    def joint_positions(self):
        return Q_HOME.copy()


class FakeBackend:
    """A GraspTable of two objects with a mesh each; every attempt moves the arm for 1 s
    (observer samples every 10 ms) and grasps the first object left."""

    def __init__(self):
        self.left = [1, 2]
        self.arm_observer = None
        self.rig = SimpleNamespace(arm=FakeArm(), T_world_base=np.eye(4))
        self.scene = SimpleNamespace(objects=[SimpleNamespace(instance=k, object_id=k, name=f"glass{k}")
                                              for k in (1, 2)])
        self.time_s = 0.0

    def objects(self):
        return (1, 2)

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        depth = np.full((48, 64), 0.5, np.float32)
        depth[10:20, 10:20] = 0.0  # a hole
        extras = {"depth_gt": np.full((48, 64), 0.5, np.float32), "mask": (depth == 0).astype(np.uint8)}
        return Frame(np.full((48, 64, 3), 7, np.uint8), depth, K, np.eye(4), 0.0, extras)

    def object_poses(self):
        return {k: np.eye(4) for k in self.left}

    def lookup(self, object_id):
        mesh = SimpleNamespace(vertices=np.eye(3), faces=np.array([[0, 1, 2]]))
        return SimpleNamespace(mesh=lambda: mesh)

    def attempt(self, grasp, frame):
        for _ in range(100):
            self.time_s += 0.01
            self.arm_observer(self.time_s, Q_HOME)
        key = self.left.pop(0)
        details = {"stage": "hold", "peak_force_n": 12.5, "contacts": ("left_pad <-> obj_001",)}
        return AttemptResult(GraspOutcome(True, "success", details, key), key, key)


class FakePlanner:
    """A policy that shows the recorder a planner depth, a cloud and three ranked candidates."""

    def __init__(self):
        R = np.tile(np.eye(3), (3, 1, 1))
        self.candidates = GraspGroup.from_components(np.array([0.9, 0.5, 0.1]), np.full(3, 0.05), np.full(3, 0.02),
                                                     np.full(3, 0.01), R, np.zeros((3, 3)), np.zeros(3))

    def __call__(self, frame):
        self.last = {"depth_m": np.full((48, 64), 0.25, np.float32), "cloud": np.ones((50, 3)),
                     "grasps": self.candidates}
        return Grasp(np.eye(4), 0.05, 0.02, score=0.9)


def _record_scripted_run(path):
    from envs.rerun_trials import TrialRecorder

    backend, policy = FakeBackend(), FakePlanner()
    with rl.Recording(path) as rec:
        recorder = TrialRecorder(rec, "my:plugin", backend, policy, top_k=2, motion_period_s=0.05)
        recorder.start_experiment(0, 0)
        exp = run_experiment(backend, policy, 0, 0, on_attempt=recorder.on_attempt, on_plan=recorder.on_plan)
        recorder.detach()
    assert backend.arm_observer is None
    return exp


PER_ATTEMPT = ("world/camera", "world/camera/image", "world/camera/image/rgb", "world/camera/image/depth_raw",
               "world/camera/image/depth_gt", "world/camera/image/depth_planner", "world/camera/cloud",
               "world/camera/grasps/candidates", "outcome", "outcome/success", "contact/peak_force_n",
               "contact/bodies")


def test_scripted_run_logs_every_kind_once_per_attempt(tmp_path):
    pytest.importorskip("rerun")
    exp = _record_scripted_run(tmp_path / "run.rrd")
    assert len(exp.attempts) == 2
    rows = read_rrd(tmp_path / "run.rrd")
    root = "/my_plugin"
    for entity in PER_ATTEMPT + ("world/camera/image/transparent_mask", "world/camera/image/failure_labels"):
        assert len(rows.get(f"{root}/{entity}", [])) == 2, entity
    assert len(rows[f"{root}/world/grasp/chosen"]) == 4  # planned, then recoloured by the outcome
    # the arm: its pose at each plan, then every 0.05 s of the 1 s motion (21 samples of 100 calls)
    for i in range(7):
        assert len(rows[f"{root}/world/robot/link{i}"]) == 2 * (1 + 20), i
    assert len(rows[f"{root}/world/robot/skeleton"]) == 2 * 21
    # objects: the mesh, then a pose at each plan while on the table; obj1, grasped first, is
    # cleared at the second plan
    assert len(rows[f"{root}/world/objects/obj1"]) == 3 and "Clear:is_recursive" in rows[f"{root}/world/objects/obj1"][2]
    assert len(rows[f"{root}/world/objects/obj2"]) == 3
    assert rows[f"{root}/world/objects/obj2"][0]["object_name"] == ["glass2"]


def test_scripted_run_values_round_trip(tmp_path):
    pytest.importorskip("rerun")
    _record_scripted_run(tmp_path / "run.rrd")
    rows = read_rrd(tmp_path / "run.rrd")
    root = "/my_plugin"
    first = lambda entity: rows[f"{root}/{entity}"][0]  # noqa: E731
    assert [r["attempt"] for r in rows[f"{root}/outcome"]] == [1, 2]
    # the raw depth: uint16 millimetres, 500 mm on the table, 0 in the hole
    depth = first("world/camera/image/depth_raw")
    fmt = depth["DepthImage:format"][0]
    pixels = np.frombuffer(bytes(depth["DepthImage:buffer"][0]), np.uint16).reshape(fmt["height"], fmt["width"])
    assert depth["DepthImage:meter"] == [1000.0] and pixels[0, 0] == 500 and pixels[15, 15] == 0
    planner = first("world/camera/image/depth_planner")
    assert np.frombuffer(bytes(planner["DepthImage:buffer"][0]), np.uint16)[0] == 250
    # the pinhole carries the real intrinsics (column-major) and the image size
    pinhole = first("world/camera/image")
    np.testing.assert_allclose(np.reshape(pinhole["Pinhole:image_from_camera"][0], (3, 3)).T, K, rtol=1e-6)
    assert pinhole["Pinhole:resolution"] == [[64.0, 48.0]]
    assert sum(first("world/camera/image/transparent_mask")["SegmentationImage:buffer"][0]) == 100  # the hole
    failure = np.array(first("world/camera/image/failure_labels")["SegmentationImage:buffer"][0])
    assert np.bincount(failure, minlength=6)[[1, 2]].tolist() == [64 * 48 - 100, 100]  # correct, missing
    assert len(first("world/camera/cloud")["Points3D:positions"]) == 50
    boxes = first("world/camera/grasps/candidates")
    assert len(boxes["Boxes3D:centers"]) == 2 * 4  # top-2 of 3 candidates, 4 boxes each
    link6 = rows[f"{root}/world/robot/link6"]
    for row in (link6[0], link6[5]):  # at the plan, then along the motion (sent as columns)
        np.testing.assert_allclose(row["Transform3D:translation"][0], forward_kinematics(Q_HOME)[:3, 3], atol=1e-6)
    assert len(rows[f"{root}/world/robot/skeleton"][5]["LineStrips3D:strips"][0]) == 7  # base .. flange
    assert first("outcome")["TextLog:text"][0].startswith("success")
    assert first("outcome/success")["Scalars:scalars"] == [1.0]
    assert first("contact/peak_force_n")["Scalars:scalars"] == [12.5]
    assert first("contact/bodies")["TextLog:text"] == ["left_pad <-> obj_001"]


def test_grasp_trials_rerun_records_a_simulated_run(tmp_path):
    pytest.importorskip("mitsuba")
    pytest.importorskip("rerun")
    from sim.physics.robot_config import RobotWorldConfig
    from sim.sim_devices import home_joints
    from transcg.geometry import D435

    main = load_script("grasp_trials").main
    path = tmp_path / "trials.rrd"
    results = main(["--experiments", "1", "--num-objects", "2", "--camera", "ideal", "--image-size", "320x180",
                    "--depth", "gt", "--seed", "3", "--rerun", str(path), "--strip", str(tmp_path / "strip"),
                    "--no-progress"])
    n = results["total"]["num_attempts"]
    assert n >= 1 and len(list((tmp_path / "strip").glob("*.png"))) == n  # the PNG strips are kept
    rows = read_rrd(path)
    for entity in PER_ATTEMPT + ("world/camera/image/transparent_mask", "world/camera/image/failure_labels"):
        assert len(rows.get(f"/gt/{entity}", [])) == n, entity
    assert {f"/gt/world/objects/obj{k}" for k in (1, 2)} <= set(rows)
    # the arm through the motion: many samples per attempt, starting at home
    links = rows["/gt/world/robot/link6"]
    assert len(links) > 20 * n
    cfg = RobotWorldConfig()
    T_flange = cfg.T_world_base @ forward_kinematics(home_joints(cfg))
    np.testing.assert_allclose(links[0]["Transform3D:translation"][0], T_flange[:3, 3], atol=2e-3)
    pinhole = rows["/gt/world/camera/image"][0]
    np.testing.assert_allclose(np.reshape(pinhole["Pinhole:image_from_camera"][0], (3, 3)).T,
                               D435.scaled_K(320, 180), rtol=1e-6)
    kinds = [r["TextLog:text"][0].split(":")[0] for r in rows["/gt/outcome"]]
    assert kinds == [a["kind"] for a in results["experiments"][0]["attempt_list"]]


def test_the_env_wrapper_logs_every_step(tmp_path):
    pytest.importorskip("mitsuba")
    pytest.importorskip("rerun")
    import gymnasium as gym

    import envs  # noqa: F401  (registers TransparentGrasp-v0)
    from envs.rerun_env import RerunRecorder

    env = RerunRecorder(gym.make("TransparentGrasp-v0", image_size=(64, 36), quality="preview", scene_type="isolated",
                                 num_objects=1, camera="ideal", action_frame="world", depth="inpaint", max_steps=2),
                        tmp_path / "env.rrd")
    kinds = []
    try:
        env.reset(seed=3)
        for _ in range(2):  # a grasp in the air above the table centre: it fails, the episode goes on
            action = np.array([0, 0, 0.25, 0, 0, -1, 0, 1, 0, 0.05, 0.0], np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            kinds.append(info["kind"])
            if terminated or truncated:
                break
    finally:
        env.close()
    rows = read_rrd(tmp_path / "env.rrd")
    for entity in PER_ATTEMPT[:6] + ("outcome", "contact/peak_force_n", "world/grasp/chosen"):
        assert f"/env/{entity}" in rows, entity
    assert [r["TextLog:text"][0].split(":")[0] for r in rows["/env/outcome"]] == kinds
    assert len(rows["/env/world/camera/image/rgb"]) == len(kinds)
    assert "/env/world/objects/obj1" in rows


def test_view_dataset_records_samples_with_meshes_at_their_poses(tmp_path):
    pytest.importorskip("rerun")
    import trimesh

    from transcg.layout_writer import DatasetWriter

    w, h = 64, 48
    root = tmp_path / "data"
    writer = DatasetWriter(root, image_size=(w, h))
    T_cam_obj = np.eye(4)
    T_cam_obj[:3, 3] = (0.01, -0.02, 0.6)
    for pid in range(3):
        gt = np.full((h, w), 0.8, np.float32)
        mask = np.zeros((h, w), bool)
        mask[10:30, 20:40] = True
        raw = np.where(mask, 0.0, gt).astype(np.float32)
        normals = np.broadcast_to(np.array([0, 0, -1], np.float32), (h, w, 3))
        writer.write_sample(1, pid, 1, np.zeros((h, w, 3), np.uint8), raw, gt, mask, normals, {7: T_cam_obj})
    writer.write_scene_metadata(1, "isolated", "test", [7], valid={1: [0, 1, 2], 2: []})
    writer.finalize()
    (root / "models").mkdir()
    trimesh.creation.box((0.05, 0.05, 0.1)).export(root / "models" / "007_box.obj")

    summary = load_script("view_dataset").main([str(root), "--cameras", "1", "--max-views", "2",
                                                "--out", str(tmp_path / "ds.rrd")])
    assert summary == {"samples": 2, "scenes": [1], "meshes": 1}
    rows = read_rrd(tmp_path / "ds.rrd")
    for entity in ("world/camera/image", "world/camera/image/rgb", "world/camera/image/depth_raw",
                   "world/camera/image/depth_gt", "world/camera/image/transparent_mask"):
        assert len(rows.get(f"/d435/{entity}", [])) == 2, entity
    obj = rows["/d435/world/objects/obj7"]
    meshes = [r for r in obj if "Mesh3D:vertex_positions" in r]
    assert len(meshes) == 1 and len(meshes[0]["Mesh3D:vertex_positions"]) == 8  # a box, logged once
    poses = [r for r in obj if "Transform3D:translation" in r]
    assert len(poses) == 2  # its pose in each view
    np.testing.assert_allclose(poses[0]["Transform3D:translation"][0], T_cam_obj[:3, 3], atol=1e-6)
    depth = rows["/d435/world/camera/image/depth_gt"][0]
    assert np.frombuffer(bytes(depth["DepthImage:buffer"][0]), np.uint16)[0] == 800
    assert [r["view"] for r in rows["/d435/world/camera/image/rgb"]] == [0, 1]


def test_quaternions_match_scipys():
    from scipy.spatial.transform import Rotation

    rotations = Rotation.random(200, random_state=0)
    for R, q in zip(rotations.as_matrix(), rotations.as_quat()):
        ours = rl.quaternion_xyzw(R)
        assert min(np.abs(ours - q).max(), np.abs(ours + q).max()) < 1e-9  # q and -q are one rotation
    for R in (np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):  # trace <= 0 too
        np.testing.assert_allclose(Rotation.from_quat(rl.quaternion_xyzw(R)).as_matrix(), R, atol=1e-12)
