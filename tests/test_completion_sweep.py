"""The completion sweep: its ladder, resuming a killed sweep, the findings read off known points,
the table/JSON/plot, and (slow) the zero-error oracle reproducing the gt row on a tiny real run."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

import envs.completion_sweep as sweep
from envs.completion_sweep import PointResult, SweepConfig, SweepPoint, is_done, point_options, run_point
from envs.sweep_report import crossing, findings, markdown_table, write_sweep_outputs
from grasping.device_protocols import Frame
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp
from grasping.trials import AttemptResult, run_experiment

ROW = Grasp(np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]), 0.05, 0.02, score=0.8)


def test_the_default_ladder_meets_the_goals():
    points = SweepConfig().points()
    kinds = [p.kind for p in points]
    assert kinds.count("bias") >= 5 and kinds.count("noise") >= 5 and kinds.count("phantom") >= 4
    assert points[0] == SweepPoint("oracle", 0.0, "gt") and SweepConfig().min_attempts >= 30
    assert {p.spec for p in points if p.kind == "reference"} == {"raw", "inpaint", "dfnet"}
    assert "degraded:noise=0.02" in {p.spec for p in points}  # corr 8 px is the default: not in the spec
    # ground-truth sources: ideal camera, no RGB; raw: the D435, no RGB; DFNet: both
    cheap, raw, dfnet = (point_options(SweepPoint(k, 0.0, s), SweepConfig())
                         for k, s in (("bias", "degraded:bias=0.02"), ("reference", "raw"), ("reference", "dfnet")))
    assert (cheap.camera, cheap.renders_rgb(), raw.camera, raw.renders_rgb(), dfnet.camera, dfnet.renders_rgb()) == (
        "ideal", False, "d435", False, "d435", True)
    with pytest.raises(ValueError, match="references"):
        SweepConfig(references=("gt",))


class FakeBackend:
    """Two objects per experiment; the attempts' outcomes depend on the seed only."""

    resets: list = []
    fail_at: int | None = None

    def __init__(self, opts):
        self.opts = opts

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def reset(self, seed):
        if FakeBackend.fail_at is not None and len(FakeBackend.resets) == FakeBackend.fail_at:
            raise KeyboardInterrupt  # the sweep killed mid-way
        FakeBackend.resets.append(seed)
        self.seed, self.left = seed, [1, 2]
        self.script = [seed % 2 == 0, True, True]

    def objects(self):
        return (1, 2)

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        return Frame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.eye(3), np.eye(4))

    def attempt(self, grasp, frame):
        ok, target = self.script.pop(0), self.left[0]
        if ok:
            self.left.remove(target)
        return AttemptResult(GraspOutcome(ok, "success" if ok else "empty", {}), target, target if ok else None)

    def describe(self):
        return {"scene_seed": self.seed}


class FakePolicy:
    def __init__(self, config):
        self.config, self.reachable, self.last = config, None, {"phantom_fraction": 0.25, "glass_rmse_m": 0.02}

    def reseed(self, seed):
        pass

    def __call__(self, frame):
        return ROW


def _fakes(monkeypatch):
    monkeypatch.setattr(sweep, "make_trials_backend", FakeBackend)
    monkeypatch.setattr(sweep, "GraspPipeline", FakePolicy)
    FakeBackend.resets, FakeBackend.fail_at = [], None


def _strip(result):
    return [dataclasses.replace(a, elapsed_s=0.0) for e in result.experiments for a in e.attempts]


def test_a_killed_sweep_resumes_from_its_experiments(monkeypatch, tmp_path):
    _fakes(monkeypatch)
    config = SweepConfig(min_attempts=7, min_experiments=1, max_experiments=6)
    point = SweepPoint("bias", 0.02, "degraded:bias=0.02")
    whole = run_point(point, config, tmp_path / "a")
    assert is_done(whole.experiments, config) and len(whole.experiments) == 3  # 2-3 attempts each, >= 7 in all
    FakeBackend.resets, FakeBackend.fail_at = [], 2
    with pytest.raises(KeyboardInterrupt):
        run_point(point, config, tmp_path / "b")
    FakeBackend.fail_at = None
    resumed = run_point(point, config, tmp_path / "b")
    seeds = point_options(point, config).experiment_seeds()
    assert FakeBackend.resets == seeds[:3]  # the third experiment only was run again
    assert _strip(resumed) == _strip(whole) and resumed.totals == whole.totals
    assert resumed.totals["phantom_fraction"] == pytest.approx(0.25)
    again = run_point(point, config, tmp_path / "b")  # done: nothing runs
    assert FakeBackend.resets == seeds[:3] and _strip(again) == _strip(whole)
    with pytest.raises(ValueError, match="another sweep"):
        run_point(point, dataclasses.replace(config, seed=5), tmp_path / "b")


class Table:
    """``n`` objects; the scripted outcomes in order, aimed at the objects in turn (success removes
    the target)."""

    def __init__(self, n, outcomes):
        self.left, self.outcomes, self.n, self.k = list(range(1, n + 1)), list(outcomes), n, 0

    def objects(self):
        return tuple(range(1, self.n + 1))

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        return Frame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.eye(3), np.eye(4))

    def attempt(self, grasp, frame):
        ok, target = self.outcomes.pop(0), self.left[self.k % len(self.left)]
        self.k += 1
        if ok:
            self.left.remove(target)
        return AttemptResult(GraspOutcome(ok, "success" if ok else "empty", {}), target, target if ok else None)


class Figures:
    """A policy with the depth figures of a pipeline; no grasp once the table's script is spent."""

    def __init__(self, table, rmse, phantom):
        self.table, self.last = table, {"glass_rmse_m": rmse, "phantom_fraction": phantom}

    def __call__(self, frame):
        return ROW if self.table.outcomes else None


def _result(kind, level, script: str, n: int, rmse: float, phantom: float = 0.0) -> PointResult:
    """A point of one experiment of ``n`` objects; ``script`` is S (success) / F per attempt."""
    table = Table(n, [c == "S" for c in script])
    exp = run_experiment(table, Figures(table, rmse, phantom))
    spec = "gt" if kind == "oracle" else f"degraded:{kind}={level}"
    return PointResult(SweepPoint(kind, level, spec), (exp,), "ideal", 60.0)


def test_findings_interpolate_the_crossing_and_find_the_last_complete_point(tmp_path):
    results = [_result("oracle", 0.0, "S" * 10, 10, 0.0),
               _result("bias", 0.01, "S" * 10, 10, 0.01),      # 100 %
               _result("bias", 0.02, "F" + "S" * 9, 9, 0.02),  # 90 %, every object grasped
               _result("bias", 0.04, "FSFSFSSSSS", 9, 0.04),   # 70 %, 7 of 9 objects
               _result("noise", 0.02, "S" * 10, 10, 0.015),
               _result("phantom", 0.1, "S" * 10, 10, 0.0, 0.1), _result("phantom", 0.3, "SFSF", 4, 0.0, 0.4)]
    assert results[3].totals["success_rate"] == pytest.approx(0.7)
    assert results[3].totals["completion_rate"] == pytest.approx(7 / 9)
    c = crossing(results[:4], "glass_rmse_m")
    t = (0.9 - 37 / 46) / (0.9 - 0.7)
    assert c["status"] == "crosses" and c["glass_rmse_m"] == pytest.approx(0.02 + t * 0.02)
    assert c["level"] == pytest.approx(0.02 + t * 0.02)
    f = findings(results)
    assert f["success_80"]["noise"]["status"] == "never" and f["hurts_most"] == "bias"
    assert f["completion_100"]["bias"]["glass_rmse_m"] == pytest.approx(0.02)
    assert f["completion_100"]["bias"]["next_completion"] == pytest.approx(7 / 9)
    assert f["success_80"]["phantom"]["status"] == "crosses"
    assert f["success_80"]["phantom"]["phantom_fraction"] == pytest.approx(0.1 + (1 - 37 / 46) / 0.5 * 0.3)
    text = markdown_table(results)
    assert "¹" in text and "| 90.0 % [60, 98] |" in text
    bias4 = next(line for line in text.splitlines() if line.startswith("| degraded:bias=0.04"))
    assert "| –¹ |" in bias4 and "| 0.040 |" in bias4  # completion below 100 %: no paper success
    paths = write_sweep_outputs(results, tmp_path, {"x": 1}, "python scripts/completion_sweep.py", 120.0)
    data = json.loads(paths["json"].read_text())
    assert len(data["points"]) == 7 and data["findings"]["hurts_most"] == "bias"
    import cv2

    img = cv2.imread(str(paths["png"]))
    assert img is not None and img.shape[1] == 1200 and (img != 255).any(axis=2).mean() > 0.02


@pytest.mark.slow
def test_zero_error_oracle_reproduces_the_gt_row_on_a_tiny_run():
    from envs.run_trials import TrialsOptions, run_trials

    os.environ.setdefault("MUJOCO_GL", "egl")
    opts = TrialsOptions(experiments=1, num_objects=3, seed=2, depths=("gt", "degraded"), camera="ideal",
                         image_size=(320, 180), skip_rgb=True)
    runs = run_trials(opts, progress=False)
    gt, zero = runs["gt"], runs["degraded"]
    strip = lambda exps: [dataclasses.replace(a, elapsed_s=0.0) for e in exps for a in e.attempts]  # noqa: E731
    assert strip(gt) == strip(zero) and len(strip(gt)) >= 1
    assert [e.grasped for e in gt] == [e.grasped for e in zero]


def test_a_camera_without_rgb_asks_for_none_and_returns_a_black_image():
    from sim.capture import CapturedView
    from sim.scene import Scene
    from sim.sim_camera import SimCamera

    class World:
        time_s = 1.5

    class Capture:
        def capture(self, scene, T_world_cam, seed, rgb=True, ground_truth=True):
            self.rgb = rgb
            return CapturedView(None if not rgb else np.full((4, 6, 3), 9, np.uint8), np.ones((4, 6), np.float32),
                                None, None, np.eye(3), np.eye(4))

    capture, scene = Capture(), Scene(seed=-1, scene_type="isolated", split="test", objects=())
    frame = SimCamera(World(), scene, capture, T_world_cam=np.eye(4), with_ground_truth=False, with_rgb=False).capture()
    assert capture.rgb is False and frame.rgb.shape == (4, 6, 3) and frame.rgb.dtype == np.uint8 and not frame.rgb.any()
    lit = SimCamera(World(), scene, capture, T_world_cam=np.eye(4), with_ground_truth=False).capture()
    assert capture.rgb is True and (lit.rgb == 9).all()


def test_run_order_and_the_scripts_report_only(monkeypatch, tmp_path):
    from envs.completion_sweep import run_order, run_sweep
    from script_loader import load_script

    points = SweepConfig().points()
    order = [points[i] for i in run_order(points)]
    assert order[0].kind == "oracle" and [p.kind for p in order[-3:]] == ["reference"] * 3
    assert [p.level for p in order if p.kind == "bias"] == sorted(SweepConfig().bias_m)
    with pytest.raises(ValueError, match="not points of this sweep"):
        run_sweep(SweepConfig(), tmp_path, first=("degraded:bias=0.5",))
    _fakes(monkeypatch)
    config = SweepConfig(bias_m=(0.02,), noise_sigma_m=(), phantom_fraction=(), references=(), min_attempts=3,
                         min_experiments=1)
    run_point(SweepPoint("bias", 0.02, "degraded:bias=0.02"), config, tmp_path / "work")
    main = load_script("completion_sweep").main
    f = main(["--report-only", "--bias", "0.02", "--noise", "", "--phantom", "", "--references", "",
              "--min-attempts", "3", "--min-experiments", "1", "--work-dir", str(tmp_path / "work"),
              "--out-dir", str(tmp_path / "out")])
    assert f["success_80"] == {}  # no oracle yet: no curve to read
    table = (tmp_path / "out" / "completion_sweep_table.md").read_text()
    assert "| degraded:bias=0.02 | bias | 2 cm |" in table and (tmp_path / "out" / "completion_sweep.png").is_file()


def test_references_keep_a_plugins_keyword_arguments():
    """A plug-in reference's ``,key=value`` arguments stay with it (a naive comma split ran the plug-in
    without its weights and then refused ``weights=...`` as a spec)."""
    from script_loader import load_script

    parser = load_script("completion_sweep").build_parser()
    args = parser.parse_args(["--references", "raw,transcg.infer:DepthCompleter,weights=w.safetensors,gt_free=1,dfnet"])
    assert args.references == ("raw", "transcg.infer:DepthCompleter,weights=w.safetensors,gt_free=1", "dfnet")


def test_plot_labels_of_plugins_are_short():
    from envs.sweep_report import plot_label

    assert plot_label("raw") == "raw" and plot_label("degraded:bias=0.02") == "degraded:bias=0.02"
    assert plot_label("transcg.infer:DepthCompleter,weights=runs/standing-e17.safetensors") == "DepthCompleter(standing-e17)"
    assert plot_label("docs/examples/my_completion.py:make_completion,scale=0.5") == "make_completion"
