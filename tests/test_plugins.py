"""Depth-completion plug-ins (transcg/plugins.py): loading from a module or a .py file, an error
naming the plug-in for each way one can be bad, a failure during a trial recorded as a
``plugin_error`` attempt (continue or stop), and the example plug-in of docs/examples (a torch
module loading its own safetensors weights) through a tiny grasp trial and a tiny Table II eval."""

from __future__ import annotations

import csv
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from grasping.depth_sources import FrameDepth, build_completion, check_depth_spec, split_depth_list
from grasping.device_protocols import Frame
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp
from grasping.trials import AttemptResult, TrialConfig, run_experiment, write_csv
from transcg.plugins import (PluginError, is_plugin_spec, load_plugin, parse_plugin_spec,
                             probe_frame)
from script_loader import load_script

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "examples" / "my_completion.py"

PLUGIN = '''
import numpy as np

class Net:
    name = "net"
    def __init__(self, scale=1.0, fail_after=None, device=None):
        self.config = {"scale": scale}
        self.scale, self.fail_after, self.calls, self.device = scale, fail_after, 0, device
    def complete(self, rgb, depth_m, K):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("cuda out of memory")
        return np.where(depth_m > 0, depth_m, 0.6).astype(np.float32) * self.scale

def make(**kwargs):
    return Net(**kwargs)

def make_int():
    return 42

def make_nameless():
    net = Net()
    net.name = ""
    return net

def make_bad_shape():
    net = Net()
    net.complete = lambda rgb, depth_m, K: np.zeros((2, 2), np.float32)
    return net

def make_nan():
    net = Net()
    net.complete = lambda rgb, depth_m, K: np.full(depth_m.shape, np.nan, np.float32)
    return net

def make_raises():
    raise OSError("weights.safetensors not found")
'''


@pytest.fixture
def plugin_file(tmp_path):
    path = tmp_path / "user_net.py"
    path.write_text(textwrap.dedent(PLUGIN))
    return path


def test_spec_syntax_and_keyword_arguments():
    assert parse_plugin_spec("lab.nets:make,width=320,tag=a,on=true") == ("lab.nets", "make",
                                                                          {"width": 320, "tag": "a", "on": True})
    assert is_plugin_spec("docs/examples/my_completion.py:make_completion")
    assert not is_plugin_spec("raw") and not is_plugin_spec("degraded:bias=0.02,noise=0.01")
    # a comma list keeps a plug-in's key=value pairs with it, and the pipeline accepts the spec
    assert split_depth_list("raw,a.b:make,scale=2,gt") == ("raw", "a.b:make,scale=2", "gt")
    assert check_depth_spec("a.b:make,scale=2") == "a.b:make,scale=2"


def test_a_plugin_loads_from_a_file_with_its_arguments_and_the_device(plugin_file):
    plugin = load_plugin(f"{plugin_file}:make,scale=2.0", device="cpu")
    assert plugin.name == "net" and plugin.config == {"plugin": f"{plugin_file}:make,scale=2.0", "scale": 2.0}
    assert plugin.inner.device == "cpu"  # the factory takes **kwargs: the run's device is passed
    rgb, depth, K = probe_frame((64, 48))
    out = plugin.complete(rgb, depth, K)
    assert out.dtype == np.float32 and out[0, 0] == pytest.approx(1.4) and out[24, 32] == pytest.approx(1.2)
    # the same through the pipeline's depth sources
    source = build_completion(f"{plugin_file}:make")
    assert source.name == "net"


def test_a_plugin_loads_from_a_module_on_the_path(plugin_file, monkeypatch):
    monkeypatch.syspath_prepend(str(plugin_file.parent))
    assert load_plugin("user_net:make").name == "net"


@pytest.mark.parametrize("spec, message", [
    ("no_such_module_xyz:make", r"no module named 'no_such_module_xyz'"),
    ("{dir}/missing.py:make", r"no such file"),
    ("{file}:nothing", r"has no callable 'nothing' \(it defines: .*make"),
    ("{file}:make_raises", r"make_raises\(\) raised OSError: weights.safetensors not found"),
    ("{file}:make_int", r"returned a int without name, config, complete"),
    ("{file}:make_nameless", r"name must be a non-empty str"),
    ("{file}:make,scale=1000", r"median .* it looks like millimetres"),
    ("{file}:make_bad_shape", r"returned shape \(2, 2\); expected \(360, 640\)"),
    ("{file}:make_nan", r"NaN/inf pixels"),
    ("not a spec", r"must be MODULE:FACTORY"),
])
def test_bad_plugins_fail_on_load_naming_the_plugin(plugin_file, spec, message):
    spec = spec.format(dir=plugin_file.parent, file=plugin_file)
    with pytest.raises(PluginError, match=message) as err:
        load_plugin(spec)
    assert spec in str(err.value)  # the message names the plug-in
    assert "\n" not in str(err.value)


def test_grasp_trials_reports_a_bad_plugin_in_one_line(plugin_file):
    main = load_script("grasp_trials").main
    with pytest.raises(SystemExit) as err:
        main(["--depth", f"{plugin_file}:make_nan", "--camera", "ideal", "--no-progress"])
    assert str(err.value).startswith("error: ") and "make_nan" in str(err.value) and "NaN" in str(err.value)


class TwoObjectTable:
    """Two objects; every grasp succeeds."""

    def __init__(self):
        self.left = [1, 2]

    def objects(self):
        return (1, 2)

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        return Frame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 0.5, np.float32), np.eye(3), np.eye(4))

    def attempt(self, grasp, frame):
        key = self.left.pop(0)
        return AttemptResult(GraspOutcome(True, "success", {"stage": "hold"}, key), key, key)


def _policy(plugin):
    depth = FrameDepth(plugin)

    def policy(frame):
        depth(frame)
        return Grasp(np.eye(4), 0.05, 0.02, score=0.5)

    return policy


@pytest.mark.parametrize("choice", ["continue", "stop"])
def test_a_plugin_failing_during_a_trial_is_a_recorded_attempt(plugin_file, choice, tmp_path):
    plugin = load_plugin(f"{plugin_file}:make,fail_after=2")  # the load's check is call 1
    exp = run_experiment(TwoObjectTable(), _policy(plugin), config=TrialConfig(on_plugin_error=choice))
    kinds = [a.kind for a in exp.attempts]
    assert kinds[0] == "success" and kinds[1] == "plugin_error"
    failed = exp.attempts[1]
    assert not failed.success and failed.target is None and failed.grasp == ()
    assert "cuda out of memory" in failed.error and "make,fail_after=2" in failed.error
    if choice == "stop":
        assert len(exp.attempts) == 2 and exp.end_reason == "plugin_error"
    else:  # it goes on failing until the attempt cap (3 × 2 objects), blamed on no object
        assert len(exp.attempts) == 6 and exp.end_reason == "attempt_limit"
    assert exp.to_dict()["attempt_list"][1]["error"] == failed.error  # kept in the JSON and the CSV
    write_csv(tmp_path / "t.csv", {"mine": [exp]})
    with open(tmp_path / "t.csv", newline="") as f:
        assert [r["error"] for r in csv.DictReader(f)][:2] == ["", failed.error]


def test_trial_config_rejects_an_unknown_choice():
    with pytest.raises(ValueError, match="on_plugin_error"):
        TrialConfig(on_plugin_error="ignore")


# -- the example plug-in of docs/examples ------------------------------------------------------------
def _example(**kwargs):
    args = "".join(f",{k}={v}" for k, v in kwargs.items())
    return load_plugin(f"{EXAMPLE}:make_completion{args}", device="cpu")


def test_example_plugin_loads_its_weights_file(tmp_path):
    pytest.importorskip("torch")
    from safetensors.torch import load_file, save_file

    from grasping.depth_sources import inpaint_depth

    rgb, depth, K = probe_frame()
    shipped = _example()
    assert shipped.name == "my-refiner" and shipped.config["weights"] == "my_refiner.safetensors"
    # the shipped weights are a zero-correction initialisation: the row reproduces inpainting
    np.testing.assert_array_equal(shipped.complete(rgb, depth, K), inpaint_depth(depth))
    # weights whose head adds 1 cm everywhere: the plug-in really runs the file it is given
    state = load_file(str(EXAMPLE.with_name("my_refiner.safetensors")))
    state["head.bias"] = state["head.bias"] + 0.01
    save_file(state, str(tmp_path / "plus1cm.safetensors"))
    shifted = _example(weights=tmp_path / "plus1cm.safetensors").complete(rgb, depth, K)
    np.testing.assert_allclose(shifted - inpaint_depth(depth), 0.01, atol=1e-6)


def test_example_converts_a_torch_checkpoint(tmp_path):
    torch = pytest.importorskip("torch")
    example = load_plugin(f"{EXAMPLE}:make_completion")
    module = __import__(type(example.inner).__module__)
    net = module.TinyRefiner()
    torch.save({"model": net.state_dict(), "epoch": 3}, tmp_path / "ckpt.pt")
    out = module.from_checkpoint(tmp_path / "ckpt.pt", tmp_path / "ckpt.safetensors")
    loaded = _example(weights=out).inner.model.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in net.state_dict().items())


def _tiny_dataset(root: Path, size=(64, 48)) -> Path:
    """One test scene × 2 views of camera 1: a plane at 0.8 m with a box the sensor misses."""
    from transcg.layout_writer import DatasetWriter

    w, h = size
    writer = DatasetWriter(root, image_size=size)
    rng = np.random.default_rng(0)
    for pid in range(2):
        gt = np.full((h, w), 0.8, np.float32)
        mask = np.zeros((h, w), bool)
        mask[10:25, 20:40] = True
        gt[mask] = 0.7
        raw = np.where(mask, 0.0, gt).astype(np.float32)
        normals = np.broadcast_to(np.array([0, 0, -1], np.float32), (h, w, 3))
        writer.write_sample(1, pid, 1, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), raw, gt, mask, normals,
                            {1: np.eye(4)})
    writer.write_scene_metadata(1, "isolated", "test", [1], valid={1: [0, 1], 2: []})
    writer.finalize()
    return root


def test_example_plugin_gets_a_table_ii_row(tmp_path, capsys):
    pytest.importorskip("torch")
    root = _tiny_dataset(tmp_path / "data")
    load_script("eval_dfnet").main(["--data-root", str(root), "--cameras", "1", "--image-size", "64", "48",
                                    "--methods", "inpaint", "--depth", f"{EXAMPLE}:make_completion"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split()[0] for ln in lines[2:4]] == ["inpainting", "my-refiner"]
    out = json.loads(lines[-1])
    mine, inpaint = out["results"][f"{EXAMPLE}:make_completion"]["all"], out["results"]["inpaint"]["all"]
    assert mine["num_images"] == 2 and mine["rmse"] == pytest.approx(inpaint["rmse"], abs=1e-6)  # zero correction
    assert out["plugins"][f"{EXAMPLE}:make_completion"]["name"] == "my-refiner" and out["plugin_errors"] == {}


def test_example_plugin_through_a_tiny_grasp_trial(tmp_path):
    pytest.importorskip("mitsuba")
    main = load_script("grasp_trials").main
    spec = f"{EXAMPLE}:make_completion"
    results = main(["--experiments", "1", "--num-objects", "2", "--camera", "ideal", "--image-size", "320x180",
                    "--depth", spec, "--seed", "3", "--json", str(tmp_path / "t.json"), "--device", "cpu",
                    "--no-progress"])
    data = json.loads((tmp_path / "t.json").read_text())
    assert list(data["runs"]) == [spec] and data["config"]["depths"] == [spec]
    total = results["total"]
    assert total["num_attempts"] >= 1 and total["num_objects"] == 2
    assert all(a["kind"] != "plugin_error" for a in data["experiments"][0]["attempt_list"])


ENV = dict(image_size=(64, 36), quality="preview", scene_type="isolated", num_objects=1, camera="ideal")


def test_the_gym_env_takes_a_plugin_as_its_depth_source():
    pytest.importorskip("mitsuba")
    import gymnasium as gym

    import envs  # noqa: F401  (registers TransparentGrasp-v0)
    from grasping.depth_sources import inpaint_depth

    env = gym.make("TransparentGrasp-v0", depth=f"{EXAMPLE}:make_completion", device="cpu", **ENV)
    try:
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs) and "plugin_error" not in info
        np.testing.assert_array_equal(obs["depth_completed"], inpaint_depth(obs["depth"]))  # zero correction
    finally:
        env.close()


@pytest.mark.parametrize("choice", ["continue", "stop"])
def test_a_plugin_failing_in_the_gym_env_is_reported(plugin_file, choice):
    pytest.importorskip("mitsuba")
    import gymnasium as gym

    import envs  # noqa: F401

    # call 1 is the load's check, call 2 the reset's observation, call 3 the step's
    env = gym.make("TransparentGrasp-v0", depth=f"{plugin_file}:make,fail_after=2", on_plugin_error=choice,
                   action_frame="world", **ENV)
    try:
        obs, info = env.reset(seed=3)
        assert obs["depth_completed"].max() > 0 and "plugin_error" not in info
        action = np.array([0, 0, 0.05, 0, 0, -1, 0, 1, 0, 0.05, 0.0], np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        assert "cuda out of memory" in info["plugin_error"] and obs["depth_completed"].max() == 0
        assert env.observation_space.contains(obs)
        assert truncated == (choice == "stop") or terminated
    finally:
        env.close()


def test_paper_adds_the_plugins_rows_after_checking_them(plugin_file, monkeypatch, tmp_path):
    import envs.paper_table as paper_table

    script = load_script("grasp_trials")
    seen = {}

    class Stop(Exception):
        pass

    def fake_run_paper(opts, depths, **kwargs):
        seen["depths"], seen["device"] = depths, opts.device
        raise Stop

    monkeypatch.setattr(paper_table, "run_paper", fake_run_paper)
    spec = f"{plugin_file}:make,scale=1.0"
    with pytest.raises(Stop):
        script.main(["--paper", "--depth", f"raw,{spec}", "--device", "cpu", "--out-dir", str(tmp_path)])
    assert seen == {"depths": paper_table.PAPER_DEPTHS + (spec,), "device": "cpu"}
    # a bad plug-in stops --paper before any row runs, in one line naming it
    seen.clear()
    with pytest.raises(SystemExit, match="make_nan"):
        script.main(["--paper", "--depth", f"{plugin_file}:make_nan", "--out-dir", str(tmp_path)])
    assert seen == {}
