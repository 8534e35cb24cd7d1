"""The paper's trial protocol: book-keeping and rates on scripted tables, JSON/CSV/Table V output, a
one-experiment smoke run of scripts/grasp_trials.py in simulation, and the real backend against
the loopback fakes (the command sequence of a grasp; an unsafe grasp refused before anything moves)."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from grasping.device_protocols import Frame
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp
from grasping.trials import (AttemptResult, ProtocolState, TrialConfig, format_table_v, paper_success_cell,
                             results_dict, run_experiment, wilson_interval, write_csv, write_json)
from script_loader import load_script

REPO = Path(__file__).resolve().parents[1]
ROW = Grasp(np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]), 0.05, 0.02, score=0.8)


class ScriptedTable:
    """A GraspTable whose attempts follow a script of (kind, target) pairs."""

    def __init__(self, keys, script):
        self.keys, self.left, self.script, self.captures = tuple(keys), list(keys), list(script), 0

    def objects(self):
        return self.keys

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        self.captures += 1
        return Frame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.eye(3), np.eye(4))

    def attempt(self, grasp, frame):
        kind, target = self.script.pop(0)
        removed = target if kind == "success" else None
        if removed is not None:
            self.left.remove(removed)
        details = {"stage": "test", "collision": f"left_pad <-> obj_{target:03d}" if kind == "collision" else None}
        return AttemptResult(GraspOutcome(kind == "success", kind, details), target, removed)


def test_protocol_until_clear_counts_and_rates():
    script = [("success", 1), ("collision", 2), ("empty", 2), ("success", 2), ("slipped", None), ("success", 3)]
    table = ScriptedTable([1, 2, 3], script)
    exp = run_experiment(table, lambda frame: ROW, index=0, seed=11)
    c = exp.counts
    assert exp.end_reason == "clear" and exp.grasped == (1, 2, 3)
    assert (c["num_objects"], c["num_attempts"], c["num_grasped"], c["num_successes"]) == (3, 6, 3, 3)
    assert c["success_rate"] == pytest.approx(3 / 6) and c["completion_rate"] == 1.0
    assert [a.kind for a in exp.attempts] == [k for k, _ in script] and table.captures == 6
    assert [a.contact for a in exp.attempts[:3]] == ["", "left_pad <-> obj_002", ""]


def test_protocol_ends_when_one_object_fails_three_times():
    script = [("empty", 2), ("success", 1), ("collision", 2), ("slipped", 2), ("success", 3)]
    exp = run_experiment(ScriptedTable([1, 2, 3], script), lambda frame: ROW)
    assert exp.end_reason == "failed" and len(exp.attempts) == 4 and exp.grasped == (1,)
    assert exp.counts["completion_rate"] == pytest.approx(1 / 3)
    assert exp.counts["success_rate"] == pytest.approx(1 / 4)  # successful attempts / attempts
    assert exp.counts["paper_success_rate"] is None  # objects left: the paper's formula does not apply


def test_no_grasp_and_attempt_limit_end_experiments():
    none = run_experiment(ScriptedTable([1], []), lambda frame: None)
    assert none.end_reason == "no_grasp" and none.attempts == () and none.counts["success_rate"] is None
    blameless = [("empty", None)] * 10
    capped = run_experiment(ScriptedTable([1, 2], blameless), lambda frame: ROW,
                            config=TrialConfig(max_attempts_per_object=2))
    assert capped.end_reason == "attempt_limit" and len(capped.attempts) == 4
    state = ProtocolState([5, 6])
    state.record(AttemptResult(GraspOutcome(False, "collision"), 5, None, lost=(6,)))
    assert state.remaining() == (5,) and state.lost == [6] and state.failures[5] == 1


def test_table_v_json_and_csv_add_up(tmp_path):
    exps = [run_experiment(ScriptedTable([1, 2], [("success", 1), ("success", 2)]), lambda f: ROW, 0, 1),
            run_experiment(ScriptedTable([1, 2, 3], [("empty", 1), ("success", 1), ("success", 2),
                                                     ("success", 3)]), lambda f: ROW, 1, 2)]
    runs = {"gt": exps}
    text = format_table_v(exps, title="T")
    total_row = next(line for line in text.splitlines() if line.strip().startswith("total"))
    cells = [c.strip() for c in total_row.split("|")]
    # 5 objects, 6 attempts: paper 5/6, ours 5 successes / 6 attempts, completion 5/5
    assert cells[:4] == ["total", "5", "6", "83.3 %"]
    assert cells[4] == "83.3 % [44, 97]" and cells[5] == "100.0 % [57, 100]"
    assert "paper success (objects/attempts)" in text and "success (successes/attempts)" in text
    write_json(tmp_path / "r.json", runs, {"note": "x"})
    write_csv(tmp_path / "r.csv", runs)
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["total"] == results_dict(runs, {})["total"]
    assert data["total"]["num_attempts"] == sum(e["num_attempts"] for e in data["experiments"]) == 6
    assert data["total"]["success_rate"] == pytest.approx(5 / 6)
    # every object grasped: the paper's objects / attempts is defined and kept, per experiment and in total
    assert data["total"]["paper_success_rate"] == pytest.approx(5 / 6)
    assert [e["paper_success_rate"] for e in data["experiments"]] == pytest.approx([1.0, 3 / 4])
    rows = list(csv.DictReader((tmp_path / "r.csv").open()))
    assert len(rows) == 6 and [r["kind"] for r in rows].count("success") == 5
    assert all(r["contact"] == "" for r in rows)


def test_paper_and_our_success_rates_differ_when_objects_are_left():
    # 3 objects; object 1 fails three times: the paper's 3 objects / 3 attempts would read 100 %,
    # but its formula assumes every object grasped, so it is not defined here; ours is 0 / 3.
    exp = run_experiment(ScriptedTable([1, 2, 3], [("empty", 1)] * 3), lambda f: ROW)
    c = exp.counts
    assert c["paper_success_rate"] is None and c["success_rate"] == 0.0 and c["completion_rate"] == 0.0
    assert paper_success_cell(c, str, "-*") == "-*"
    assert json.loads(json.dumps(c))["paper_success_rate"] is None  # JSON null
    assert c["success_ci95"] == pytest.approx([0.0, 0.5615], abs=1e-4)


def test_wilson_interval_known_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(37, 46) == pytest.approx((0.6683, 0.8935), abs=1e-4)  # the paper's 80.4 %
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(0.7225, abs=1e-4) and hi == pytest.approx(1.0)
    assert wilson_interval(0, 0) is None
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


# ----------------------------------------------------------------------------- simulation smoke
def test_grasp_trials_script_one_experiment_smoke(tmp_path):
    pytest.importorskip("mitsuba")
    main = load_script("grasp_trials").main

    out = tmp_path / "trials.json"
    results = main(["--experiments", "1", "--num-objects", "2", "--camera", "ideal", "--image-size", "320x180",
                    "--depth", "gt", "--seed", "3", "--json", str(out), "--csv", str(tmp_path / "t.csv"),
                    "--strip", str(tmp_path / "strip"), "--no-progress"])
    data = json.loads(out.read_text())
    assert data["total"] == results["total"]
    (exp,) = data["experiments"]
    attempts = exp["attempt_list"]
    assert exp["num_objects"] == 2 == len(exp["objects"]) and exp["num_attempts"] == len(attempts) >= 1
    per_object = sum(sum(a["target"] == k for a in attempts) for k in exp["objects"])
    assert per_object + sum(a["target"] is None for a in attempts) == exp["num_attempts"]
    assert exp["num_grasped"] == sum(a["success"] for a in attempts) == len(exp["grasped"])
    if exp["num_attempts"]:
        assert exp["success_rate"] == pytest.approx(exp["num_successes"] / exp["num_attempts"])
    assert exp["completion_rate"] == pytest.approx(exp["num_grasped"] / exp["num_objects"])
    assert exp["end_reason"] in ("clear", "failed", "no_grasp", "attempt_limit")
    assert len(list((tmp_path / "strip").glob("*.png"))) == exp["num_attempts"]
    assert len((tmp_path / "t.csv").read_text().strip().splitlines()) == exp["num_attempts"] + 1


def test_missing_weights_fail_fast_naming_the_training_script(tmp_path, capsys):
    main = load_script("grasp_trials").main

    with pytest.raises(SystemExit, match="train_dfnet.py"):
        main(["--depth", "dfnet", "--dfnet-weights", str(tmp_path / "missing.safetensors"), "--no-progress"])
    with pytest.raises(SystemExit, match="real"):
        main(["--backend", "real", "--depth", "gt", "--real-config", "x.json"])


# ------------------------------------------------------------------------ real backend on fakes
HOME_Q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
TCP_OFFSET = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
T_BASE_CAM = np.array([[0.0, -1.0, 0.0, -0.5], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
R_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # approach -z, closing +x


@pytest.fixture
def real_cell(monkeypatch, tmp_path):
    from envs.real import (ArmConfig, CameraConfig, GripperConfig, HandEyeCalibration, RealConfig, SafetyLimits,
                           save_calibration)
    from envs.real.kinematics import pose_to_vector, vector_to_pose
    from grasping.robot_model import forward_kinematics
    from real_fakes import EventLog, FakeRobotiqServer, FakeUR, fake_pyrealsense2, fake_rtde_modules

    events = EventLog()
    ur = FakeUR(HOME_Q, lambda q: pose_to_vector(forward_kinematics(q, "ur5e") @ vector_to_pose(TCP_OFFSET)), events)
    control, receive = fake_rtde_modules(ur)
    monkeypatch.setitem(sys.modules, "rtde_control", control)
    monkeypatch.setitem(sys.modules, "rtde_receive", receive)
    rgb, depth = np.zeros((4, 6, 3), np.uint8), np.full((4, 6), 800, np.uint16)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(
        rgb, depth, 0.001, "Intel RealSense D435", (927.17, 927.37, 651.32, 349.62), events))
    server = FakeRobotiqServer(events, object_pos=200)
    calib = save_calibration(HandEyeCalibration("eye_to_hand", T_BASE_CAM, camera_serial="123"), tmp_path / "c.json")

    def config(execute, tracker_url=None):
        from envs.real import TrackerConfig

        return RealConfig(tracker=TrackerConfig(url=tracker_url) if tracker_url else None,arm=ArmConfig(robot_ip="127.0.0.1", tcp_offset=TCP_OFFSET, poll_period_s=0.001,
                                        motion_timeout_margin_s=0.5),
                          safety=SafetyLimits(workspace_min_m=(-0.8, -0.5, 0.02), workspace_max_m=(-0.2, 0.3, 0.6)),
                          calibration_path=calib, gripper=GripperConfig(port=server.port, timeout_s=1.0,
                                                                        motion_timeout_s=2.0),
                          camera=CameraConfig(model="d435", serial="123"), execute=execute)

    yield config, events
    server.close()


def world_grasp(xyz, width=0.05, depth=0.02):
    T_world_grasp = np.eye(4)
    T_world_grasp[:3, :3], T_world_grasp[:3, 3] = R_DOWN, xyz
    return Grasp(T_world_grasp, width, depth, score=0.9)


def motions(events):
    return [e for e in events.items if e[0] in ("moveL", "moveJ", "stopL", "stopJ")]


def test_real_backend_trial_command_sequence_of_a_grasp(real_cell):
    from envs.backends.real import RealBackend, RealBackendConfig
    from envs.real.kinematics import vector_to_pose
    from grasping.execute import ExecuteConfig

    config, events = real_cell
    cfg = RealBackendConfig(real_config=config(True), execute=True, num_objects=1,
                            execute_config=ExecuteConfig(hold_s=0.0))
    with RealBackend(cfg) as backend:
        backend.reset(0)
        exp = run_experiment(backend, lambda frame: world_grasp((-0.5, -0.1, 0.12)))
    assert exp.end_reason == "clear" and exp.counts["num_grasped"] == 1 and exp.attempts[0].kind == "success"
    moves = motions(events)
    assert [m[0] for m in moves] == ["moveL", "moveL", "moveL", "moveL", "moveJ"]
    np.testing.assert_allclose([vector_to_pose(m[1])[2, 3] for m in moves[:4]], [0.2, 0.1, 0.25, 0.40], atol=1e-6)
    np.testing.assert_allclose(moves[4][1], HOME_Q, atol=1e-9)
    lines = [e[1] if e[0] == "robotiq" else e[0] for e in events.items]
    first, lift = lines.index("moveL"), [i for i, n in enumerate(lines) if n == "moveL"][2]
    close = next(i for i, n in enumerate(lines) if n.startswith("SET POS 255"))
    assert first < close < lift and lines.index("SET POS 0 SPE 255 FOR 0") < first
    assert "stopL" not in lines and lines[-1] == "recv.disconnect"


def test_real_backend_refuses_unsafe_grasps_before_anything_moves(real_cell):
    from envs.backends.real import RealBackend, RealBackendConfig
    from grasping.execute import ExecuteConfig

    config, events = real_cell
    too_fast = ExecuteConfig(transit_speed_mps=0.6, hold_s=0.0)  # above the 0.25 m/s safety cap
    with RealBackend(RealBackendConfig(real_config=config(True), execute=True, num_objects=1,
                                       execute_config=too_fast)) as backend:
        backend.reset(0)
        frame = backend.capture()
        outside = backend.attempt(world_grasp((-0.5, 0.45, 0.12)), frame)  # y outside the box
        fast = backend.attempt(world_grasp((-0.5, -0.1, 0.12)), frame)
    assert outside.outcome.kind == "unreachable" and outside.outcome.details["stage"] == "plan"
    assert fast.outcome.kind == "unsafe" and "cap" in fast.outcome.details["error"]
    assert [m[0] for m in motions(events)] == ["stopJ"]  # the refusal stops the arm; no motion was ever sent


def _write_real_config(path, cfg, **sections):
    """The real-backend config file a user would write for the loopback fakes of ``cfg``
    (dry run), plus any extra top-level ``sections`` (e.g. ``cell``)."""
    path.write_text(json.dumps({"arm": {"robot_ip": "127.0.0.1", "tcp_offset": list(TCP_OFFSET), "poll_period_s": 0.001},
                                "gripper": {"port": cfg.gripper.port}, "calibration_path": str(cfg.calibration_path),
                                "camera": {"model": "d435", "serial": "123", "color_size": [6, 4]},
                                "safety": {"workspace_min_m": [-0.8, -0.5, 0.02], "workspace_max_m": [-0.2, 0.3, 0.6]},
                                **sections}))
    return path


def test_real_backend_dry_run_through_the_env_moves_nothing(real_cell, tmp_path):
    import gymnasium as gym
    import envs  # noqa: F401
    from envs.real.config import RealConfig

    config, events = real_cell
    cfg = config(False)
    path = _write_real_config(tmp_path / "real.json", cfg)
    assert RealConfig.from_file(path).execute is False
    env = gym.make("TransparentGrasp-v0", backend="real", real_config=str(path), num_objects=2)
    try:
        obs, _ = env.reset(seed=0)
        from envs.transparent_grasp import grasp_to_action

        frame = env.unwrapped.backend.last_frame
        _, reward, terminated, truncated, info = env.step(grasp_to_action(world_grasp((-0.5, -0.1, 0.12)).transformed(np.linalg.inv(frame.T_world_cam))))
    finally:
        env.close()
    assert obs["depth"].shape == (4, 6) and reward == 0.0 and info["kind"] == "empty"
    assert motions(events) == [] and "ctrl.connect" not in events.names()


def test_real_backend_blames_failures_on_the_nearest_tracked_marker(real_cell):
    from envs.backends.real import RealBackend, RealBackendConfig
    from real_fakes import FakePstServer, pst_payload

    config, events = real_cell
    markers = {4: (-0.5, -0.1, 0.05), 9: (-0.35, 0.1, 0.05)}
    def pose(xyz):
        T = np.eye(4)
        T[:3, 3] = xyz
        return T

    pst = FakePstServer(pst_payload({k: (pose(v), 0.0003) for k, v in markers.items()}))
    try:
        cfg = RealBackendConfig(real_config=config(False, pst.url), num_objects=5, T_world_tracker=tuple(map(tuple, np.eye(4))))
        with RealBackend(cfg) as backend:
            backend.reset(0)
            exp = run_experiment(backend, lambda frame: world_grasp((-0.36, 0.09, 0.06)))
    finally:
        pst.close()
    assert exp.objects == (4, 9) and exp.end_reason == "failed"  # dry run: the gripper never holds anything
    assert [a.target for a in exp.attempts] == [9, 9, 9] and {a.kind for a in exp.attempts} == {"empty"}
    assert motions(events) == []


def test_grasp_trials_script_real_backend_dry_run(real_cell, tmp_path):
    main = load_script("grasp_trials").main

    config, events = real_cell
    cfg = config(False)
    path = _write_real_config(tmp_path / "real.json", cfg)
    results = main(["--backend", "real", "--real-config", str(path), "--experiments", "2", "--num-objects", "3",
                    "--depth", "raw,inpaint", "--no-progress"])
    assert set(results["runs"]) == {"raw", "inpaint"} and len(results["experiments"]) == 2
    assert all(e["num_objects"] == 3 for e in results["experiments"]) and results["config"]["execute"] is False
    assert motions(events) == [] and "ctrl.connect" not in events.names()


@pytest.mark.slow
@pytest.mark.parametrize("physics,camera", [("pybullet", "l515"), ("mujoco", "d435")])
def test_grasp_trials_script_sensor_models_and_engines(tmp_path, physics, camera):
    pytest.importorskip("mitsuba")
    main = load_script("grasp_trials").main

    results = main(["--experiments", "2", "--num-objects", "3", "--engine", physics, "--camera", camera,
                    "--depth", "raw,inpaint,gt", "--seed", "5", "--no-progress"])
    for run in results["runs"].values():
        assert len(run["experiments"]) == 2 and run["total"]["num_objects"] == 6
        assert run["total"]["num_attempts"] == sum(len(e["attempt_list"]) for e in run["experiments"])
    seeds = {name: [e["seed"] for e in run["experiments"]] for name, run in results["runs"].items()}
    assert len({tuple(s) for s in seeds.values()}) == 1  # identical scenes for every depth source


def test_real_backend_carries_a_grasped_object_to_the_config_drop_point(real_cell):
    import dataclasses

    from envs.backends.real import RealBackend, RealBackendConfig
    from envs.real.config import CellPoses
    from envs.real.kinematics import vector_to_pose
    from grasping.execute import ExecuteConfig

    config, events = real_cell
    real = dataclasses.replace(config(True), cell=CellPoses(drop_xyz_m=(-0.3, 0.2, 0.35)))
    cfg = RealBackendConfig(real_config=real, execute=True, num_objects=1, execute_config=ExecuteConfig(hold_s=0.0))
    with RealBackend(cfg) as backend:
        backend.reset(0)
        exp = run_experiment(backend, lambda frame: world_grasp((-0.5, -0.1, 0.12)))
    assert exp.end_reason == "clear" and exp.attempts[0].kind == "success"
    moves = [vector_to_pose(m[1])[:3, 3] for m in motions(events) if m[0] == "moveL"]
    # pre-grasp, approach, lift to 0.25, up to the drop height, across to the drop point, retreat
    np.testing.assert_allclose(moves[3], [-0.5, -0.1, 0.35], atol=1e-6)
    np.testing.assert_allclose(moves[4], [-0.3, 0.2, 0.35], atol=1e-6)
    lines = [e[1] if e[0] == "robotiq" else e[0] for e in events.items]
    fifth = [i for i, n in enumerate(lines) if n == "moveL"][4]
    assert any(n.startswith("SET POS 0") for n in lines[fifth:])  # released at the drop point


def test_real_cell_poses_outside_the_workspace_are_refused(real_cell, tmp_path):
    import dataclasses

    from envs.backends.real import RealBackend, RealBackendConfig
    from envs.real.config import CellPoses

    config, _ = real_cell
    with pytest.raises(ValueError, match="drop_xyz_m.*outside the workspace"):
        dataclasses.replace(config(False), cell=CellPoses(drop_xyz_m=(0.5, 0.0, 0.3)))  # x above -0.2
    with pytest.raises(ValueError, match="home_joints_rad put the TCP"):
        dataclasses.replace(config(False), cell=CellPoses(home_joints_rad=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    ok = dataclasses.replace(config(False), cell=CellPoses(drop_xyz_m=(-0.3, 0.2, 0.35), home_joints_rad=tuple(HOME_Q)))
    with pytest.raises(ValueError, match="drop_xyz_m"):  # a command-line value is checked the same way
        RealBackend(RealBackendConfig(real_config=ok, drop_xyz_m=(-0.3, 0.2, 0.9)))
    backend = RealBackend(RealBackendConfig(real_config=ok, home_joints=tuple(HOME_Q + 0.1)))
    assert backend.cell.drop_xyz_m == (-0.3, 0.2, 0.35)  # from the file
    np.testing.assert_allclose(backend.cell.home_joints_rad, HOME_Q + 0.1)  # the override wins


def test_grasp_trials_script_passes_cell_poses_to_the_real_backend(real_cell, tmp_path):
    main = load_script("grasp_trials").main

    config, events = real_cell
    cfg = config(False)
    path = _write_real_config(tmp_path / "real.json", cfg, cell={"drop_xyz_m": [-0.3, 0.2, 0.35]})
    base = ["--backend", "real", "--real-config", str(path), "--experiments", "1", "--num-objects", "2",
            "--depth", "raw", "--no-progress"]
    results = main(base + ["--home-joints", ",".join(map(str, HOME_Q))])
    assert results["config"]["home_joints"] == list(HOME_Q) and results["experiments"][0]["num_objects"] == 2
    with pytest.raises(SystemExit, match="outside the workspace"):
        main(base + ["--drop-xyz", "0.5,0,0.3"])


def test_sim_trial_scenes_are_seen_whole_by_the_camera():
    import dataclasses

    from envs.backends.sim import SimBackend, SimBackendConfig

    backend = SimBackend(SimBackendConfig(camera="ideal", num_objects=(7, 8), split="test"))
    scene = backend._make_scene(661058651)  # the paper run's experiment whose flask was cut at 0.55 m
    assert 7 <= len(scene.objects) <= 8
    assert min(backend.fraction_in_view(o) for o in scene.objects) >= 0.999
    obj = scene.objects[0]
    T = np.array(obj.T_world_obj, dtype=np.float64)
    T[0, 3] -= 2.0  # two metres towards the arm: behind the image's top border
    assert backend.fraction_in_view(dataclasses.replace(obj, T_world_obj=T)) == 0.0


def test_experiment_seeds_do_not_depend_on_the_experiment_count():
    from envs.run_trials import TrialsOptions

    five = TrialsOptions(experiments=5, seed=4).experiment_seeds()
    assert TrialsOptions(experiments=2, seed=4).experiment_seeds() == five[:2]
    assert len(set(five)) == 5 and TrialsOptions(experiments=5, seed=5).experiment_seeds() != five


def test_a_policy_with_report_hears_every_outcome():
    heard = []

    class Listening:
        def __call__(self, frame):
            return ROW

        def report(self, grasp, success):
            heard.append((grasp is ROW, success))

    run_experiment(ScriptedTable([1, 2], [("empty", 1), ("success", 1), ("success", 2)]), Listening())
    assert heard == [(True, False), (True, True), (True, True)]


def test_a_touch_reaches_the_policy_only_with_an_outcome_that_has_one():
    heard = []

    class TouchTable(ScriptedTable):
        def attempt(self, grasp, frame):
            result = super().attempt(grasp, frame)
            if result.outcome.kind == "empty":  # a guarded approach stopped on one finger
                result.outcome.details["touch_world"] = (0.1, 0.2, 0.05)
            return result

    class Listening:
        def __call__(self, frame):
            return ROW

        def report(self, grasp, success, touch_world=None):
            heard.append((success, touch_world))

    run_experiment(TouchTable([1], [("empty", 1), ("success", 1)]), Listening())
    assert heard == [(False, (0.1, 0.2, 0.05)), (True, None)]


def test_the_pipeline_remembers_failed_grasps_until_the_next_experiment():
    from grasping.pipeline import GraspPipeline, PipelineConfig

    pipeline = GraspPipeline(PipelineConfig(depth="gt", avoid_failed_m=0.03))
    pipeline.report(ROW, True)
    pipeline.report(ROW, False)
    assert len(pipeline.failed) == 1
    np.testing.assert_allclose(pipeline.failed[0], ROW.tcp_pose()[:3, 3])  # the contact centre
    pipeline.reseed(5)
    assert pipeline.failed == []


def test_the_paper_table_quotes_every_option_that_shaped_its_rows():
    command = load_script("grasp_trials").table_command
    argv = ["--paper", "--workers", "2", "--network-rgb", "--out-dir=runs/x", "--no-progress",
            "--planner", "ray_approach_max_deg=30", "--out-dir", "docs", "--seed", "7"]
    assert command(argv) == ("python scripts/grasp_trials.py --paper --network-rgb --planner "
                             "ray_approach_max_deg=30 --seed 7")
    assert command(["--paper", "--depth", "a b"]) == "python scripts/grasp_trials.py --paper --depth 'a b'"


def test_demo_help_shows_the_trials_options_and_runs_nothing(capfd):
    assert load_script("demo").main(["--help"]) == 0
    out = capfd.readouterr().out
    assert "--guarded-approach" in out and "demo finished" not in out and "TransCG-Sim demo" not in out
