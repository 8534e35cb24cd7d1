"""Table V on the simulated robot: the paper's protocol for every depth source on identical scenes.

``run_paper(TrialsOptions(...))`` runs the protocol (5 experiments of 7–8 novel objects; grasp
until the table is clear or one object has failed 3 times) for raw, inpainted, DFNet-completed
(the shipped network and the exact DFNet) and ground-truth depth on the same experiment seeds, on ``opts.engine``, and the ground-truth
(oracle) row on pybullet too. A depth source whose weights are missing is skipped with the reason.
The oracle row uses the ``ideal`` camera: it reads only the rendered ground-truth depth, which is
the same whatever the sensor model, so the stereo/ToF simulation would be wasted time; for the same
reason the rows whose depth never looks at the RGB (raw, inpaint, gt) do not render it.

:func:`markdown_table` and :func:`bar_chart_png` turn the rows into Table V (docs/table_v_sim.md,
quoted in the README) and a bar chart (success and completion rates with their Wilson 95 %
intervals). The chart is drawn with OpenCV (already a dependency), so no plotting package is needed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.run_trials import TrialsOptions, run_in_processes, run_trials
from grasping.depth_sources import spec_rgb_grid, spec_uses_sensor
from grasping.pipeline import GraspPipeline, MissingWeightsError, PipelineConfig
from grasping.trials import PAPER_SUCCESS_FOOTNOTE, ExperimentRecord, paper_success_cell, phantom_cell, total, write_json
from transcg.io import atomic_write_bytes, atomic_write_text

#: Table V's rows: ``dfnet`` is the shipped network, ``dfnet_paper`` the exact DFNet (the issue asks for both).
PAPER_DEPTHS = ("raw", "inpaint", "dfnet", "dfnet_paper", "gt")
#: What each DFNet row runs, in the table's depth column (the model cards: transcg/weights/*.json).
ROW_NAMES = {"dfnet": "dfnet (shipped: GatedHeightDFNet)", "dfnet_paper": "dfnet_paper (the paper's DFNet)"}
ORACLE_ENGINES = ("mujoco", "pybullet")


@dataclass(frozen=True)
class PaperRow:
    """One depth source on one engine.

    Attributes:
        engine, depth, camera: what ran.
        experiments: the protocol's records (empty when skipped).
        wall_s: the wall time of its experiments, summed (seconds; with workers, over processes).
        skipped: why the row did not run (e.g. missing DFNet weights), else ``""``.
    """

    engine: str
    depth: str
    camera: str
    experiments: tuple = ()
    wall_s: float = 0.0
    skipped: str = ""

    @property
    def totals(self) -> dict | None:
        return total(self.experiments) if self.experiments else None


def paper_options(**overrides) -> TrialsOptions:
    """The paper's protocol as trials options: 5 experiments of 7–8 test (novel) objects, the
    D435-like camera at the default render quality; ``overrides`` are other TrialsOptions fields."""
    base = dict(experiments=5, num_objects=(7, 8), split="test", camera="d435", quality="default")
    return TrialsOptions(**{**base, **overrides})


def _row_options(opts: TrialsOptions, engine: str, depth: str) -> TrialsOptions:
    """The trials options of one row: ``depth`` on ``engine``."""
    camera = opts.camera if spec_uses_sensor(depth) else "ideal"
    # a row whose depth never looks at the RGB skips its render (most of a capture), unless an image
    # log (strips, a Rerun recording) shows it (TrialsOptions.skip_rgb None, unless asked to render)
    skip_rgb = False if opts.skip_rgb is False else None
    # network_rgb: only for a row that reads the RGB through a nearest resize (a plug-in reads all of it)
    network_rgb = opts.network_rgb if spec_rgb_grid(depth) is not None else False
    return dataclasses.replace(opts, depths=(depth,), engine=engine, camera=camera, skip_rgb=skip_rgb,
                               network_rgb=network_rgb)


def _row(run: TrialsOptions, records) -> PaperRow:
    records = tuple(records)
    return PaperRow(run.engine, run.depths[0], run.camera, records, round(sum(e.extra["wall_s"] for e in records), 1))


def run_paper(opts: TrialsOptions, depths=PAPER_DEPTHS, oracle_engines=ORACLE_ENGINES,
              progress: bool = True, workers: int = 1) -> list[PaperRow]:
    """Every depth source on ``opts.engine`` and the oracle on each of ``oracle_engines``, all on
    the experiment seeds of ``opts.seed`` (identical scenes).

    ``workers`` > 1 runs the experiments of all rows in that many processes
    (:func:`envs.run_trials.run_in_processes`: the same records, the DFNet rows' experiments first),
    without a progress bar per row. A row's ``wall_s`` sums its experiments' wall times.
    """
    jobs = [(opts.engine, d) for d in depths]
    if "gt" in depths:
        jobs += [(e, "gt") for e in oracle_engines if e != opts.engine]
    runs = [_row_options(opts, engine, depth) for engine, depth in jobs]
    skipped = {}
    for k, run in enumerate(runs):
        try:  # a missing weights file skips its row, before anything runs
            GraspPipeline(run.pipeline_config(run.depths[0]))
        except MissingWeightsError as err:
            skipped[k] = str(err)
    ready = [k for k in range(len(runs)) if k not in skipped]
    if workers > 1:
        done = run_in_processes([runs[k] for k in ready], workers, progress)
    else:
        done = [run_trials(runs[k], progress=progress) for k in ready]
    rows = dict(zip(ready, (_row(runs[k], result[runs[k].depths[0]]) for k, result in zip(ready, done))))
    for k, why in skipped.items():
        rows[k] = PaperRow(runs[k].engine, runs[k].depths[0], runs[k].camera, skipped=why)
    return [rows[k] for k in range(len(runs))]


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _ci(interval) -> str:
    return "" if interval is None else f" [{100 * interval[0]:.0f}, {100 * interval[1]:.0f}]"


def markdown_table(rows: list[PaperRow], paper_note: bool = True) -> str:
    """Table V as markdown: one line per row, both success rates (the paper's only where completion
    is 100 %, a dash with a footnote elsewhere), completion, intervals, the share of the planner's
    cloud more than 3 cm in front of the true surface, time."""
    head = ("| depth | engine | camera | objects | attempts | paper success (objects / attempts)¹ "
            "| success (successes / attempts) [95 % CI] | completion (grasped / objects) [95 % CI] "
            "| phantoms² | time (its experiments, summed) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if r.skipped:
            lines.append(f"| {ROW_NAMES.get(r.depth, r.depth)} | {r.engine} | {r.camera} | – | – | "
                         f"skipped: {r.skipped.split('. ')[0]} "
                         f"| | | | |")
            continue
        c = r.totals
        lines.append(f"| {ROW_NAMES.get(r.depth, r.depth)} | {r.engine} | {r.camera} | {c['num_objects']} | "
                     f"{c['num_attempts']} | "
                     f"{paper_success_cell(c, _pct, '–¹')} | {_pct(c['success_rate'])}{_ci(c['success_ci95'])} | "
                     f"{_pct(c['completion_rate'])}{_ci(c['completion_ci95'])} | {phantom_cell(c, _pct)} | "
                     f"{r.wall_s / 60:.1f} min |")
    if paper_note:
        lines.append("| *paper, DFNet (real UR5)* | – | D435 | 37 | 46 | 80.4 % | 80.4 % [67, 89] | 100.0 % [91, 100] "
                     "| – | – |")
    return "\n".join(lines) + "\n\n" + TABLE_FOOTNOTES


#: The footnotes under every markdown Table V.
TABLE_FOOTNOTES = (f"¹ {PAPER_SUCCESS_FOOTNOTE[0].upper()}{PAPER_SUCCESS_FOOTNOTE[1:]}; success (successes / "
                   f"attempts) is the column that is always defined.  \n"
                   f"² Phantoms: share of the planner's cloud lying more than 3 cm in front of the true surface at "
                   f"its pixel, mean over the attempts (simulation only); in brackets the part of it off the "
                   f"transparent mask, where the sensor saw the true surface and the completion invented one.")


def bar_chart_png(rows: list[PaperRow], path, title: str = "Table V, simulated") -> Path:
    """Grouped bars (success, completion) per row with Wilson 95 % whiskers, written as a PNG."""
    import cv2

    done = [r for r in rows if not r.skipped]
    w, h, left, bottom, top = 160 + 150 * max(1, len(done)), 420, 70, 80, 50
    img = np.full((h, w, 3), 255, np.uint8)
    y_of = lambda v: int(round(h - bottom - v * (h - bottom - top)))  # noqa: E731
    for v in np.linspace(0, 1, 6):
        cv2.line(img, (left, y_of(v)), (w - 20, y_of(v)), (225, 225, 225), 1)
        cv2.putText(img, f"{int(100 * v)}%", (left - 50, y_of(v) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    colours = ((180, 119, 31), (14, 127, 255))  # BGR: blue = success, orange = completion
    for i, r in enumerate(done):
        c, x0 = r.totals, left + 30 + 150 * i
        for j, (rate, ci) in enumerate(((c["success_rate"], c["success_ci95"]),
                                        (c["completion_rate"], c["completion_ci95"]))):
            x = x0 + 55 * j
            cv2.rectangle(img, (x, y_of(rate or 0.0)), (x + 45, y_of(0.0)), colours[j], -1)
            if ci is not None:
                cx = x + 22
                cv2.line(img, (cx, y_of(ci[0])), (cx, y_of(ci[1])), (0, 0, 0), 2)
                for v in ci:
                    cv2.line(img, (cx - 8, y_of(v)), (cx + 8, y_of(v)), (0, 0, 0), 2)
        cv2.putText(img, r.depth, (x0, h - bottom + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
        cv2.putText(img, r.engine, (x0, h - bottom + 42), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (80, 80, 80), 1)
    cv2.putText(img, title, (left, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.65, (0, 0, 0), 1)
    for j, name in enumerate(("success (successes/attempts)", "completion (grasped/objects)")):
        cv2.rectangle(img, (left + 260 * j, h - 22), (left + 260 * j + 14, h - 8), colours[j], -1)
        cv2.putText(img, name, (left + 260 * j + 20, h - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError(f"could not encode the chart for {path}")
    atomic_write_bytes(path, png.tobytes())
    return path


def write_paper_outputs(rows: list[PaperRow], out_dir, config: dict, command: str) -> dict[str, Path]:
    """``table_v_sim.md`` (the markdown table and the command that made it), ``.png`` (the bar
    chart) and ``.json`` (every attempt; ``config`` and the skipped rows) in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wall = config.get("wall_time_s", sum(r.wall_s for r in rows))
    paths = {"md": out / "table_v_sim.md", "png": out / "table_v_sim.png", "json": out / "table_v_sim.json"}
    atomic_write_text(paths["md"], f"{markdown_table(rows)}\n\nMade by `{command}` in {wall / 60:.1f} min.\n")
    bar_chart_png(rows, paths["png"])
    skipped = {f"{r.depth}/{r.engine}": r.skipped for r in rows if r.skipped}
    write_json(paths["json"], runs_of(rows), {**config, "skipped": skipped})
    return paths


def runs_of(rows: list[PaperRow]) -> dict[str, list[ExperimentRecord]]:
    """The rows that ran, keyed ``depth/engine`` (for ``grasping.trials.write_json`` / CSV)."""
    return {f"{r.depth}/{r.engine}": list(r.experiments) for r in rows if not r.skipped}


def per_object_oracle(engine: str = "mujoco", tries: int = 3, seed: int = 1000, names=None,
                      progress: bool = True) -> dict[str, list[str]]:
    """Each test object alone on the table, grasped from ground-truth depth once per scene seed.

    Args:
        engine: physics engine. tries: scenes per object (seeds ``seed .. seed + tries - 1``).
        names: object names (default: the 12 test objects).
    Returns:
        ``{name: [outcome kind per try]}`` (``"no_grasp"`` when the planner found none).
    """
    from tqdm import tqdm

    from envs.backends.sim import SimBackend, SimBackendConfig
    from sim.objects import targets

    names = list(names or (s.name for s in targets("test")))
    out = {}
    for name in tqdm(names, desc=f"oracle per object ({engine})", disable=not progress):
        backend = SimBackend(SimBackendConfig(engine=engine, camera="ideal", scene_type="isolated",
                                              object_names=(name,)))
        kinds = []
        for k in range(tries):
            backend.reset(seed + k)
            frame = backend.capture()
            grasp = GraspPipeline(PipelineConfig(depth="gt"), reachable=backend.reachable, seed=k)(frame)
            kinds.append("no_grasp" if grasp is None else backend.attempt(grasp, frame).outcome.kind)
        out[name] = kinds
    return out


def per_object_markdown(results: dict[str, dict[str, list[str]]]) -> str:
    """``{engine: per_object_oracle(...)}`` as a markdown table: successes / tries and the kinds."""
    engines = list(results)
    lines = ["| object | " + " | ".join(f"{e}: grasped / tries (outcomes)" for e in engines) + " |",
             "|---|" + "---|" * len(engines)]
    for name in next(iter(results.values())):
        cells = []
        for e in engines:
            kinds = results[e][name]
            cells.append(f"{kinds.count('success')} / {len(kinds)} ({', '.join(kinds)})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    totals = [f"{sum(k.count('success') for k in r.values())} / {sum(len(k) for k in r.values())}"
              for r in results.values()]
    lines.append("| **total** | " + " | ".join(totals) + " |")
    return "\n".join(lines)
