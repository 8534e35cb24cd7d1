"""Table V in simulation: the markdown table, the bar chart and the skipped DFNet row."""

from __future__ import annotations

import numpy as np
import pytest

from envs.paper_table import PaperRow, bar_chart_png, markdown_table, paper_options, run_paper, runs_of
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp
from grasping.trials import AttemptResult, run_experiment

ROW = Grasp(np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]), 0.05, 0.02, score=0.8)


class Table:
    """Three objects; the script's outcomes in order (success removes the target)."""

    def __init__(self, script):
        self.left, self.script = [1, 2, 3], list(script)

    def objects(self):
        return (1, 2, 3)

    def remaining(self):
        return tuple(self.left)

    def capture(self):
        from grasping.device_protocols import Frame

        return Frame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.eye(3), np.eye(4))

    def attempt(self, grasp, frame):
        ok, target = self.script.pop(0)
        if ok:
            self.left.remove(target)
        return AttemptResult(GraspOutcome(ok, "success" if ok else "empty", {"stage": "t"}), target,
                             target if ok else None)


def _rows():
    clear = run_experiment(Table([(True, 1), (False, 2), (True, 2), (True, 3)]), lambda f: ROW)
    stuck = run_experiment(Table([(True, 1), (False, 2), (False, 2), (False, 2)]), lambda f: ROW)
    return [PaperRow("mujoco", "gt", "ideal", (clear,), 90.0),
            PaperRow("mujoco", "raw", "d435", (stuck,), 120.0),
            PaperRow("mujoco", "dfnet", "d435", skipped="--depth dfnet needs DFNet weights. Train them")]


def test_markdown_table_has_both_success_rates_completion_and_intervals():
    text = markdown_table(_rows())
    lines = text.splitlines()
    assert "paper success (objects / attempts)" in lines[0] and "[95 % CI]" in lines[0]
    gt = next(line for line in lines if line.startswith("| gt |"))
    # 3 objects, 4 attempts: paper 3/4, ours 3/4 [30, 95], completion 3/3 [44, 100]
    assert "| 3 | 4 | 75.0 % | 75.0 % [30, 95] | 100.0 % [44, 100] | – | 1.5 min |" in gt
    raw = next(line for line in lines if line.startswith("| raw |"))
    # objects/attempts (75 %) would flatter it: completion is below 100 %, so a dash with a footnote
    assert "| 3 | 4 | –¹ | 25.0 % [5, 70] | 33.3 % [6, 79] |" in raw
    paper = next(line for line in lines if line.startswith("| *paper"))
    assert "skipped: --depth dfnet needs DFNet weights" in text and "80.4 %" in paper
    assert lines[-2].startswith("¹ Paper success") and lines[-1].startswith("² Phantoms")
    assert set(runs_of(_rows())) == {"gt/mujoco", "raw/mujoco"}


def test_bar_chart_is_a_png(tmp_path):
    import cv2

    path = bar_chart_png(_rows(), tmp_path / "docs" / "chart.png")
    img = cv2.imread(str(path))
    assert img is not None and img.shape == (420, 160 + 150 * 2, 3)
    assert (img != 255).any(axis=2).mean() > 0.05  # bars, whiskers and labels were drawn


def test_missing_dfnet_weights_skip_the_row_with_the_reason(tmp_path):
    opts = paper_options(dfnet_weights=str(tmp_path / "missing.safetensors"))
    assert opts.experiments == 5 and opts.num_objects == (7, 8) and opts.split == "test"
    (row,) = run_paper(opts, depths=("dfnet",), progress=False)
    assert row.depth == "dfnet" and not row.experiments and "missing.safetensors" in row.skipped


def test_per_object_markdown_counts_successes():
    from envs.paper_table import per_object_markdown

    text = per_object_markdown({"mujoco": {"cup": ["success", "success", "slipped"], "jar": ["success"] * 3},
                                "pybullet": {"cup": ["no_grasp"] * 3, "jar": ["success", "empty", "success"]}})
    assert "| cup | 2 / 3 (success, success, slipped) | 0 / 3 (no_grasp, no_grasp, no_grasp) |" in text
    assert text.splitlines()[-1] == "| **total** | 5 / 6 | 2 / 6 |"


def test_paper_outputs_are_written_with_the_command(tmp_path):
    import json

    from envs.paper_table import write_paper_outputs

    paths = write_paper_outputs(_rows(), tmp_path / "docs", {"wall_time_s": 210.0}, "python x --paper")
    md = paths["md"].read_text()
    assert "| gt | mujoco | ideal |" in md and "Made by `python x --paper` in 3.5 min." in md
    data = json.loads(paths["json"].read_text())
    assert set(data["runs"]) == {"gt/mujoco", "raw/mujoco"} and "dfnet/mujoco" in data["config"]["skipped"]
    assert paths["png"].stat().st_size > 1000


def test_in_processes_keeps_the_job_order():
    import operator

    from envs.processes import in_processes

    jobs = [(i, 10 * i) for i in range(5)]
    assert in_processes(operator.add, jobs, workers=2) == [11 * i for i in range(5)]
    assert in_processes(operator.add, jobs, workers=1) == [11 * i for i in range(5)]


def test_frozen_heap_hides_the_set_up_and_still_collects_what_the_loop_makes():
    import gc
    import weakref

    from envs.processes import frozen_heap

    class Node:
        pass

    def cycle():
        a, b = Node(), Node()
        a.other, b.other = b, a
        return weakref.ref(a)

    before = cycle()  # garbage made before the block: collected as the block starts
    with frozen_heap():
        assert before() is None and gc.get_freeze_count() > 0
        frozen = gc.get_freeze_count()
        # Frozen objects still die by reference count, so the count may only fall; a nested
        # block that froze again would add the 1,000 tracked lists made here.
        made_since = [[] for _ in range(1000)]
        with frozen_heap():  # nested: neither freezes again nor thaws on leaving
            assert 0 < gc.get_freeze_count() <= frozen
        assert 0 < gc.get_freeze_count() <= frozen
        del made_since
        made = cycle()
        gc.collect()
        assert made() is None  # a cycle made inside the block is not frozen
    assert gc.get_freeze_count() == 0


def _without_times(experiments) -> list[dict]:
    """The records as JSON, less their wall times (which depend on the load)."""
    out = []
    for e in experiments:
        d = e.to_dict()
        d.pop("wall_s")
        d["attempt_list"] = [{k: v for k, v in a.items() if k != "elapsed_s"} for a in d["attempt_list"]]
        out.append(d)
    return out


def test_experiments_in_two_processes_match_a_serial_run():
    from envs.run_trials import TrialsOptions, run_trials

    opts = TrialsOptions(experiments=3, num_objects=1, depths=("gt",), camera="ideal", image_size=(320, 180))
    serial = run_trials(opts, progress=False)["gt"]
    parallel = run_trials(opts, progress=False, workers=2)["gt"]
    assert [e.index for e in parallel] == [0, 1, 2] and all(e.attempts for e in serial)
    assert _without_times(parallel) == _without_times(serial)
    assert all(e.extra["wall_s"] > 0 for e in parallel)


def test_a_split_run_keeps_what_a_serial_one_would(tmp_path):
    from envs.run_trials import TrialsOptions, _until_stop, run_in_processes, run_trials
    from grasping.trials import ExperimentRecord

    def record(index, reason):
        return ExperimentRecord(index, index, (), (), (), reason)

    ends = ["clear", "plugin_error", "failed"]  # a serial run with --on-plugin-error stop ends at the second
    assert [e.index for e in _until_stop([record(i, r) for i, r in enumerate(ends)])] == [0, 1]
    assert len(_until_stop([record(i, "clear") for i in range(3)])) == 3
    with pytest.raises(ValueError, match="Rerun"):
        run_in_processes([TrialsOptions(rerun=str(tmp_path / "t.rrd"))], workers=2)
    with pytest.raises(ValueError, match="no backend"):
        run_trials(TrialsOptions(), backend=object(), workers=2)


@pytest.mark.slow
def test_rows_in_two_processes_match_one_after_another():
    opts = paper_options(experiments=2, num_objects=2, camera="ideal", quality="preview", image_size=(320, 180))
    serial = run_paper(opts, depths=("raw", "gt"), oracle_engines=("mujoco",), progress=False)
    parallel = run_paper(opts, depths=("raw", "gt"), oracle_engines=("mujoco",), workers=2)
    assert [r.depth for r in parallel] == ["raw", "gt"]
    assert [_without_times(r.experiments) for r in parallel] == [_without_times(r.experiments) for r in serial]
    assert serial[1].experiments[0].attempts


def test_rows_that_never_look_at_the_rgb_skip_its_render(monkeypatch, tmp_path):
    import envs.paper_table as paper_table

    seen = {}

    def fake_run_trials(run, progress=True):
        seen[(run.engine, run.depths[0], run.strip_dir is not None)] = not run.renders_rgb()
        return {run.depths[0]: []}

    monkeypatch.setattr(paper_table, "run_trials", fake_run_trials)
    run_paper(paper_options(experiments=1), depths=("raw", "inpaint", "dfnet", "gt"), progress=False)
    assert seen == {("mujoco", "raw", False): True, ("mujoco", "inpaint", False): True,
                    ("mujoco", "dfnet", False): False, ("mujoco", "gt", False): True,
                    ("pybullet", "gt", False): True}
    seen.clear()
    run_paper(paper_options(experiments=1, strip_dir=str(tmp_path)), depths=("raw", "gt"), progress=False)
    assert not any(seen.values())  # the strips show the RGB
    run_paper(paper_options(experiments=1, rerun=str(tmp_path / "t.rrd")), depths=("raw",), progress=False)
    assert not any(seen.values())  # so does a Rerun recording
    seen.clear()
    run_paper(paper_options(experiments=1, skip_rgb=False), depths=("raw",), progress=False)
    assert seen == {("mujoco", "raw", False): False}  # asked to render


def test_trials_skip_the_rgb_by_default_only_where_nothing_looks_at_it(monkeypatch):
    import envs.run_trials as run_trials_module
    from envs.run_trials import TrialsOptions, make_trials_backend

    built = []
    monkeypatch.setattr(run_trials_module, "backend_from_options", lambda name, **kw: built.append(kw) or (None,))
    for opts in (TrialsOptions(depths=("raw", "gt")), TrialsOptions(depths=("raw", "dfnet")),
                 TrialsOptions(depths=("raw",), strip_dir="s"), TrialsOptions(depths=("raw",), skip_rgb=False)):
        make_trials_backend(opts)
    assert [b["render_rgb"] for b in built] == [False, True, True, True]
    with pytest.raises(ValueError, match="skip_rgb"):
        TrialsOptions(depths=("raw",), rerun="t.rrd", skip_rgb=True)


def test_render_every_capture_turns_the_reuse_off_in_sim_only(monkeypatch):
    import envs.run_trials as run_trials_module
    from envs.run_trials import TrialsOptions, make_trials_backend

    built = []
    monkeypatch.setattr(run_trials_module, "backend_from_options", lambda name, **kw: built.append(kw) or (None,))
    make_trials_backend(TrialsOptions(depths=("raw",)))
    make_trials_backend(TrialsOptions(depths=("raw",), render_every_capture=True))
    assert "reuse_still_m" not in built[0] and built[1]["reuse_still_m"] is None
    with pytest.raises(ValueError, match="render-every-capture"):
        TrialsOptions(depths=("raw",), backend="real", real_config="cell.json", render_every_capture=True)


def test_network_rgb_renders_the_dfnet_grid_and_only_for_sources_that_read_it(monkeypatch):
    import envs.run_trials as run_trials_module
    from envs.paper_table import _row_options
    from envs.run_trials import TrialsOptions, make_trials_backend

    built = []
    monkeypatch.setattr(run_trials_module, "backend_from_options", lambda name, **kw: built.append(kw) or (None,))
    make_trials_backend(TrialsOptions(depths=("raw", "dfnet"), network_rgb=True))
    make_trials_backend(TrialsOptions(depths=("dfnet",), network_rgb=False))
    make_trials_backend(TrialsOptions(depths=("dfnet",)))  # the default: the grid where it applies
    assert [b["rgb_grid"] for b in built] == [(320, 240), None, (320, 240)]
    with pytest.raises(ValueError, match="network-rgb"):
        TrialsOptions(depths=("dfnet", "my_module:make_net"), network_rgb=True)
    with pytest.raises(ValueError, match="network-rgb"):
        TrialsOptions(depths=("dfnet",), backend="real", real_config="cell.json", network_rgb=True)
    # by default, every pixel where the grid does not apply or the images are looked at
    assert TrialsOptions(depths=("dfnet", "my_module:make_net")).rgb_grid() is None
    assert TrialsOptions(depths=("dfnet",), backend="real", real_config="cell.json").rgb_grid() is None
    assert TrialsOptions(depths=("dfnet",), strip_dir="strips").rgb_grid() is None
    assert TrialsOptions(depths=("dfnet",), rerun="t.rrd").rgb_grid() is None
    assert TrialsOptions(depths=("dfnet",), strip_dir="strips", network_rgb=True).rgb_grid() == (320, 240)
    # Table V: a plug-in's row renders every pixel, the DFNet rows the grid (asked for or by default)
    for opts in (paper_options(network_rgb=True), paper_options()):
        assert not _row_options(opts, "mujoco", "my_module:make_net").rgb_grid()
        assert _row_options(opts, "mujoco", "dfnet_paper").rgb_grid() == (320, 240)
    assert _row_options(paper_options(network_rgb=False), "mujoco", "dfnet").rgb_grid() is None


def test_the_planners_preshape_margin_is_also_the_opening_the_gripper_executes(monkeypatch):
    """``--planner preshape_margin_m=M`` checks the fingers at the grasp width + M; the gripper must
    then open to that width, not to the default 2 cm margin, on both backends."""
    import envs.backends as backends_module
    import envs.run_trials as run_trials_module
    from envs.backends import backend_from_options
    from envs.run_trials import TrialsOptions, make_trials_backend
    from types import SimpleNamespace

    from grasping.execute import PRESHAPE_MARGIN_M

    made = []
    camera = SimpleNamespace(real_config=SimpleNamespace(camera=SimpleNamespace(color_size=(640, 360))))
    monkeypatch.setattr(backends_module, "make_backend", lambda name, config: made.append(config) or camera)
    backend_from_options("sim", preshape_margin_m=0.04, guarded_approach_n=20.0)
    backend_from_options("sim")
    assert made[0].execute.preshape_margin_m == 0.04 and made[0].execute.guarded_approach_n == 20.0
    assert made[1].execute.preshape_margin_m == PRESHAPE_MARGIN_M
    backend_from_options("real", real_config="cell.json", preshape_margin_m=0.03)
    assert made[2].execute_config.preshape_margin_m == 0.03
    assert made[2].execute_config.approach_speed_mps == 0.05  # the real arm's slow defaults are kept

    built = []
    monkeypatch.setattr(run_trials_module, "backend_from_options", lambda name, **kw: built.append(kw) or (None,))
    make_trials_backend(TrialsOptions(depths=("raw",), planner={"preshape_margin_m": 0.04}))
    make_trials_backend(TrialsOptions(depths=("raw",)))
    assert built[0]["preshape_margin_m"] == 0.04 and built[1]["preshape_margin_m"] is None
