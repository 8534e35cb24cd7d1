"""The paper's grasping-trial protocol (TransCG Table V), written against device-level interfaces.

An *experiment* puts K objects on the table and grasps until every object has been grasped or one
object has failed ``max_failures`` (3) times. Each attempt: capture a frame, ask the policy for one
grasp, execute it. Per experiment and in total (docs/architecture.md#robot-protocol):

- paper success rate = #objects / #attempts (the paper's definition: 37 / 46 = 80.4 %)
- our success rate   = #successful attempts / #attempts
- completion rate    = #grasped objects / #objects

The two success rates are the same number when every object is grasped (100 % completion, as in
all the paper's experiments); successful attempts / attempts stays meaningful when objects are
left over (objects / attempts exceeds 100 % when an experiment ends early), so the tables print
the paper's ratio only where completion is 100 % (a dash with a footnote elsewhere; the JSON keeps
the ratio). In simulation every attempt also records the share of the planner's cloud lying more
than 3 cm in front of the true surface (``phantom_fraction``), the part of that share off the
transparent mask (``phantom_off_glass``: geometry invented where the sensor saw the true surface;
the rest is glass placed too near) and the glass RMSE of its depth.
Our success and the completion rate are binomial proportions and come with Wilson 95 % score
intervals (:func:`wilson_interval`); the paper's ratio is not a proportion and has none.

Nothing here knows about simulation: a backend implements :class:`GraspTable` (sim or real) and
the caller supplies a *policy* ``policy(frame) -> Grasp (world frame) | None``. A user's
depth-completion plug-in that fails inside the policy (``transcg.plugins.PluginFailure``) makes a
``plugin_error`` attempt (no grasp, no object blamed); the experiment goes on, or with
``TrialConfig(on_plugin_error="stop")`` ends with the reason ``plugin_error``.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields
from typing import Protocol, runtime_checkable

import numpy as np

from grasping.device_protocols import Frame
from grasping.execute import GraspOutcome
from grasping.grasp_group import Grasp
from transcg.io import atomic_write_bytes, atomic_write_json
from transcg.plugins import PluginFailure

#: Why an experiment ended.
END_REASONS = ("clear", "failed", "no_grasp", "attempt_limit", "plugin_error")
#: What a depth-completion plug-in's failure does to a run (``TrialConfig.on_plugin_error``).
PLUGIN_ERROR_CHOICES = ("continue", "stop")


@dataclass(frozen=True)
class AttemptResult:
    """What one executed grasp did to the table.

    Attributes:
        outcome: the :class:`grasping.execute.GraspOutcome`.
        target: key of the object the grasp was aimed at (``None`` if it aimed at none).
        removed: key of the object taken off the table by a successful grasp, else ``None``.
        lost: keys of objects that left the table without being grasped (knocked off).
    """

    outcome: GraspOutcome
    target: int | None = None
    removed: int | None = None
    lost: tuple = ()


@runtime_checkable
class GraspTable(Protocol):
    """One experiment's table, as a backend presents it to the protocol."""

    def objects(self) -> tuple[int, ...]:
        """Keys of every object presented in this experiment."""

    def remaining(self) -> tuple[int, ...]:
        """Keys of the objects still on the table."""

    def capture(self) -> Frame:
        """A camera frame of the table now."""

    def attempt(self, grasp: Grasp, frame: Frame) -> AttemptResult:
        """Execute one world-frame grasp planned on ``frame`` and report the result."""


@dataclass(frozen=True)
class TrialConfig:
    """Protocol parameters.

    Attributes:
        max_failures: an experiment ends when one object has failed this many times (paper: 3).
        max_attempts_per_object: attempt cap = this × #objects (guards against failures that
            cannot be blamed on any object; the protocol itself never needs more than 3 × K).
        on_plugin_error: after a ``plugin_error`` attempt, ``"continue"`` the experiment or
            ``"stop"`` it (end reason ``plugin_error``).
    """

    max_failures: int = 3
    max_attempts_per_object: int = 3
    on_plugin_error: str = "continue"

    def __post_init__(self) -> None:
        if self.max_failures < 1 or self.max_attempts_per_object < 1:
            raise ValueError(f"TrialConfig.max_failures and max_attempts_per_object must be >= 1, "
                             f"got {self.max_failures}, {self.max_attempts_per_object}")
        if self.on_plugin_error not in PLUGIN_ERROR_CHOICES:
            raise ValueError(f"TrialConfig.on_plugin_error must be one of {PLUGIN_ERROR_CHOICES}, "
                             f"got {self.on_plugin_error!r}")


class ProtocolState:
    """Book-keeping of the protocol for one experiment (used by the trials and the env).

    Args:
        objects: keys of the presented objects.
        config: the protocol parameters.
    """

    def __init__(self, objects: Iterable[int], config: TrialConfig = TrialConfig()):
        self.objects = tuple(int(k) for k in objects)
        self.config = config
        self.failures = {k: 0 for k in self.objects}
        self.grasped: list[int] = []
        self.lost: list[int] = []
        self.attempts = 0
        self.successes = 0
        self.no_grasp = False
        self.plugin_stopped = False

    @property
    def max_attempts(self) -> int:
        return self.config.max_attempts_per_object * max(1, len(self.objects))

    def remaining(self) -> tuple[int, ...]:
        gone = set(self.grasped) | set(self.lost)
        return tuple(k for k in self.objects if k not in gone)

    def record(self, result: AttemptResult) -> None:
        """Count one attempt and its effect on the table."""
        self.attempts += 1
        if result.outcome.success:
            self.successes += 1
        if result.removed is not None and result.removed not in self.grasped:
            self.grasped.append(int(result.removed))
        elif not result.outcome.success and result.target in self.failures:
            self.failures[result.target] += 1
        self.lost.extend(int(k) for k in result.lost if k not in self.lost and k not in self.grasped)

    def end_reason(self) -> str | None:
        """``None`` while the experiment goes on, else one of :data:`END_REASONS`."""
        if not self.remaining():
            return "clear"
        if max(self.failures.values(), default=0) >= self.config.max_failures:
            return "failed"
        if self.no_grasp:
            return "no_grasp"
        if self.plugin_stopped:
            return "plugin_error"
        if self.attempts >= self.max_attempts:
            return "attempt_limit"
        return None


@dataclass(frozen=True)
class AttemptRecord:
    """One attempt as written to JSON/CSV."""

    experiment: int
    attempt: int
    success: bool
    kind: str
    target: int | None
    removed: int | None
    stage: str
    score: float
    width_m: float
    grasp: tuple  # the 17 floats of the GraspGroup row, world frame
    elapsed_s: float
    contact: str = ""  # the robot contact that stopped a motion ("link <-> body"), if any
    peak_force_n: float = 0.0  # largest summed external contact force of the attempt, newtons
    bodies: str = ""  # every "link <-> body" the robot touched, ";"-separated, strongest first
    # simulation only (None on the real robot): the planner's depth against the exact depth
    phantom_fraction: float | None = None  # share of the planner's cloud > 3 cm in front of the true surface
    phantom_off_glass: float | None = None  # the part of phantom_fraction off the transparent mask
    glass_rmse_m: float | None = None  # RMSE of the planner's depth on the transparent mask, metres
    error: str = ""  # a plugin_error attempt: what the plug-in did (transcg.plugins.PluginFailure)


@dataclass(frozen=True)
class ExperimentRecord:
    """One experiment: its objects, every attempt and why it ended."""

    index: int
    seed: int
    objects: tuple
    attempts: tuple
    grasped: tuple
    end_reason: str
    extra: dict = field(default_factory=dict)

    @property
    def counts(self) -> dict:
        return {**counts(len(self.objects), len(self.attempts), len(self.grasped),
                         sum(a.success for a in self.attempts)), **depth_figures(self.attempts)}

    def to_dict(self) -> dict:
        return {"index": self.index, "seed": self.seed, "objects": list(self.objects),
                "grasped": list(self.grasped), "end_reason": self.end_reason, **self.counts,
                "attempt_list": [asdict(a) | {"grasp": list(a.grasp)} for a in self.attempts],
                **self.extra}


def experiment_from_dict(d: dict) -> ExperimentRecord:
    """The :class:`ExperimentRecord` that :meth:`ExperimentRecord.to_dict` wrote (a resumed run)."""
    names = {f.name for f in fields(AttemptRecord)}
    attempts = tuple(AttemptRecord(**{k: (tuple(v) if k == "grasp" else v) for k, v in a.items() if k in names})
                     for a in d["attempt_list"])
    known = {"index", "seed", "objects", "grasped", "end_reason", "attempt_list", *counts(0, 0, 0, 0),
             *depth_figures(())}
    return ExperimentRecord(int(d["index"]), int(d["seed"]), tuple(d["objects"]), attempts, tuple(d["grasped"]),
                            str(d["end_reason"]), {k: v for k, v in d.items() if k not in known})


def _rate(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float] | None:
    """Wilson score interval (lo, hi) of a proportion k / n at the normal quantile ``z``
    (1.96: 95 %); ``None`` when n = 0. Unlike the normal approximation it stays inside [0, 1]
    and is sensible at k = n, where small trials usually are."""
    if n == 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs 0 <= k <= n, got k={k}, n={n}")
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def counts(n_objects: int, n_attempts: int, n_grasped: int, n_success: int) -> dict:
    """The Table V figures from raw counts (rates and intervals ``None`` when undefined).

    ``paper_success_rate`` is the paper's objects / attempts only where every object was grasped:
    its formula assumes so (all the paper's experiments clear the table), and an experiment that
    ends early would read above 1. Elsewhere it is ``None`` (see :data:`PAPER_SUCCESS_FOOTNOTE`);
    ``success_rate`` (successes / attempts) is always defined where there were attempts.
    """
    paper = _rate(n_objects, n_attempts) if n_grasped == n_objects else None
    return {"num_objects": n_objects, "num_attempts": n_attempts, "num_grasped": n_grasped,
            "num_successes": n_success, "paper_success_rate": paper,
            "success_rate": _rate(n_success, n_attempts), "success_ci95": _as_list(wilson_interval(n_success, n_attempts)),
            "completion_rate": _rate(n_grasped, n_objects),
            "completion_ci95": _as_list(wilson_interval(n_grasped, n_objects))}


def _as_list(interval):
    return None if interval is None else list(interval)  # JSON-ready, equal after a round trip


def total(experiments: Iterable[ExperimentRecord]) -> dict:
    """Totals over experiments: sums of the counts, then the rates of the sums, and the depth
    figures over every attempt (:func:`depth_figures`)."""
    exps = list(experiments)
    return {**counts(sum(len(e.objects) for e in exps), sum(len(e.attempts) for e in exps),
                     sum(len(e.grasped) for e in exps), sum(a.success for e in exps for a in e.attempts)),
            **depth_figures([a for e in exps for a in e.attempts])}


def depth_figures(attempts: Iterable[AttemptRecord]) -> dict:
    """Mean ``phantom_fraction``, ``phantom_off_glass`` and ``glass_rmse_m`` over the attempts
    that have them (each ``None`` when none has: the real robot has no ground truth)."""
    attempts = list(attempts)
    out = {}
    for key in ("phantom_fraction", "phantom_off_glass", "glass_rmse_m"):
        values = [getattr(a, key) for a in attempts if getattr(a, key) is not None]
        out[key] = float(np.mean(values)) if values else None
    return out


def run_experiment(table: GraspTable, policy: Callable[[Frame], Grasp | None], index: int = 0,
                   seed: int = 0, config: TrialConfig = TrialConfig(),
                   on_attempt: Callable[[AttemptRecord, Frame], None] | None = None,
                   extra: dict | None = None,
                   on_plan: Callable[[Frame, Grasp | None], None] | None = None) -> ExperimentRecord:
    """Run the protocol on a prepared table.

    Args:
        table: the table (its objects already placed).
        policy: ``frame -> Grasp`` in the world frame, or ``None`` if it finds no grasp (the
            experiment then ends with ``"no_grasp"``). A policy with a ``last`` dict (as
            ``grasping.pipeline.GraspPipeline``) that holds ``phantom_fraction``,
            ``phantom_off_glass`` or ``glass_rmse_m`` has them recorded with the attempt; one
            with a ``report(grasp, success, touch_world=None)`` method hears each attempt's
            outcome (and where one finger stopped the approach, ``grasping.execute``).
        index, seed: recorded with the experiment.
        on_attempt: called after each attempt (progress bars, image strips).
        on_plan: called with the frame and the policy's grasp (or ``None``) before the grasp is
            executed (visual logs draw what the planner saw, then the motion).
        extra: JSON-ready facts recorded with the experiment (e.g. object names).
    """
    state = ProtocolState(table.objects(), config)
    records = []
    while state.end_reason() is None:
        start = time.perf_counter()
        frame = table.capture()
        try:
            grasp = policy(frame)
        except PluginFailure as err:  # recorded as an attempt; the run is not lost
            rec = _plugin_error(index, state, err, time.perf_counter() - start)
            records.append(rec)
            if on_attempt is not None:
                on_attempt(rec, frame)
            state.plugin_stopped = config.on_plugin_error == "stop"
            continue
        if on_plan is not None:
            on_plan(frame, grasp)
        if grasp is None:
            state.no_grasp = True
            break
        result = table.attempt(grasp, frame)
        state.record(result)
        if hasattr(policy, "report"):
            touch = result.outcome.details.get("touch_world")  # only guarded approaches give one
            policy.report(grasp, bool(result.outcome.success), **({} if touch is None else {"touch_world": touch}))
        rec = _record(index, state.attempts, result, grasp, time.perf_counter() - start,
                      getattr(policy, "last", None) or {})
        records.append(rec)
        if on_attempt is not None:
            on_attempt(rec, frame)
    return ExperimentRecord(index, int(seed), state.objects, tuple(records), tuple(state.grasped),
                            state.end_reason() or "no_grasp", {**(extra or {}), "lost": list(state.lost)})


def _plugin_error(index: int, state: ProtocolState, err: PluginFailure, elapsed_s: float) -> AttemptRecord:
    """Count a plug-in failure as a failed attempt blamed on no object, and its record."""
    state.record(AttemptResult(GraspOutcome(False, "plugin_error", {"stage": "depth", "error": str(err)})))
    return AttemptRecord(index, state.attempts, False, "plugin_error", None, None, "depth", 0.0, 0.0, (), elapsed_s,
                         error=str(err))


def _record(index: int, attempt: int, result: AttemptResult, grasp: Grasp, elapsed_s: float,
            facts: dict) -> AttemptRecord:
    d = result.outcome.details
    return AttemptRecord(index, attempt, bool(result.outcome.success), result.outcome.kind, result.target,
                         result.removed, str(d.get("stage", "")), grasp.score, grasp.width_m,
                         tuple(float(v) for v in grasp.row()), elapsed_s, str(d.get("collision") or ""),
                         float(d.get("peak_force_n", 0.0)), ";".join(d.get("contacts", ())),
                         _optional_float(facts.get("phantom_fraction")), _optional_float(facts.get("phantom_off_glass")),
                         _optional_float(facts.get("glass_rmse_m")))


def _optional_float(value) -> float | None:
    return None if value is None else float(value)


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _ci(interval) -> str:
    return "" if interval is None else f" [{100 * interval[0]:.0f}, {100 * interval[1]:.0f}]"


TABLE_V_HEADER = ("experiment", "objects", "attempts", "paper success (objects/attempts)",
                  "success (successes/attempts) [95% CI]", "completion (grasped/objects) [95% CI]",
                  "phantoms", "grasped", "end")


#: The footnote of a "paper success" cell left out (:func:`paper_success_cell`).
PAPER_SUCCESS_FOOTNOTE = ("paper success = objects / attempts, the paper's formula, is printed only where every "
                          "object was grasped (completion 100 %, as in all the paper's experiments): it assumes so, "
                          "and reads above 100 % when an experiment ends early")


def paper_success_cell(c: dict, pct, dash: str) -> str:
    """The "paper success" cell of the counts ``c``: ``pct(objects / attempts)`` where every object
    was grasped, else ``dash`` (see :data:`PAPER_SUCCESS_FOOTNOTE`). ``c`` may come from a JSON
    written before :func:`counts` stored ``None`` there (a value above 1): the counts decide."""
    if c["paper_success_rate"] is None or c["num_grasped"] != c["num_objects"]:
        return dash
    return pct(c["paper_success_rate"])


def table_v_rows(experiments: Iterable[ExperimentRecord]) -> list[tuple[str, ...]]:
    """Table V cells per experiment and the total, in the order of :data:`TABLE_V_HEADER`."""
    exps = list(experiments)
    rows = [(str(e.index + 1), e.counts, e.end_reason) for e in exps] + [("total", total(exps), "")]
    return [(name, str(c["num_objects"]), str(c["num_attempts"]), paper_success_cell(c, _pct, "-*"),
             _pct(c["success_rate"]) + _ci(c["success_ci95"]), _pct(c["completion_rate"]) + _ci(c["completion_ci95"]),
             phantom_cell(c), str(c["num_grasped"]), end) for name, c, end in rows]


def phantom_cell(c: dict, pct=_pct) -> str:
    """``"26.5 % (9.6 %)"`` (``pct`` formats a share): the phantom share of the counts ``c`` and,
    in brackets, its part off the glass (a JSON written before that figure: the share alone)."""
    off = c.get("phantom_off_glass")
    return pct(c.get("phantom_fraction")) + ("" if off is None else f" ({pct(off)})")


def format_table_v(experiments: Iterable[ExperimentRecord], title: str = "") -> str:
    """The paper's Table V as text: objects, attempts, both success rates and the completion rate
    (with Wilson 95 % intervals) per experiment and in total."""
    rows = table_v_rows(experiments)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(TABLE_V_HEADER)]
    line = lambda cells: " | ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    lines = [title] if title else []
    lines += [line(TABLE_V_HEADER), "-" * len(line(TABLE_V_HEADER))] + [line(r) for r in rows]
    lines.append("success = successful attempts / attempts (always defined); completion = grasped objects / "
                 "objects; [95% CI] = Wilson score interval; phantoms = share of the planner's cloud more than 3 cm "
                 "in front of the true surface (in brackets: the part off the transparent mask; simulation only)")
    lines.append(f"* {PAPER_SUCCESS_FOOTNOTE}")
    return "\n".join(lines)


def results_dict(runs: dict[str, list[ExperimentRecord]], config: dict) -> dict:
    """JSON-ready results of one or more runs (keyed by a label such as the depth source).

    The first run's ``experiments`` and ``total`` are also at the top level.
    """
    out = {"config": config, "runs": {name: {"experiments": [e.to_dict() for e in exps],
                                             "total": total(exps)} for name, exps in runs.items()}}
    if runs:
        first = out["runs"][next(iter(runs))]
        out["experiments"], out["total"] = first["experiments"], first["total"]
    return out


def write_json(path, runs: dict[str, list[ExperimentRecord]], config: dict) -> None:
    """Write :func:`results_dict` atomically."""
    atomic_write_json(path, results_dict(runs, config))


CSV_FIELDS = ("run", "experiment", "seed", "attempt", "success", "kind", "stage", "target", "removed",
              "score", "width_m", "elapsed_s", "contact", "peak_force_n", "bodies", "phantom_fraction",
              "phantom_off_glass", "glass_rmse_m", "error")


def _opt(value) -> str:
    return "" if value is None else f"{value:.4g}"


def write_csv(path, runs: dict[str, list[ExperimentRecord]]) -> None:
    """One CSV row per attempt (run label, experiment, outcome kind, ...), written atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS)
    writer.writeheader()
    for name, exps in runs.items():
        for e in exps:
            for a in e.attempts:
                writer.writerow({"run": name, "experiment": e.index, "seed": e.seed,
                                 "attempt": a.attempt, "success": int(a.success), "kind": a.kind,
                                 "stage": a.stage, "target": "" if a.target is None else a.target,
                                 "removed": "" if a.removed is None else a.removed,
                                 "score": f"{a.score:.6g}", "width_m": f"{a.width_m:.6g}",
                                 "elapsed_s": f"{a.elapsed_s:.3f}", "contact": a.contact,
                                 "peak_force_n": f"{a.peak_force_n:.1f}", "bodies": a.bodies,
                                 "phantom_fraction": _opt(a.phantom_fraction),
                                 "phantom_off_glass": _opt(a.phantom_off_glass), "glass_rmse_m": _opt(a.glass_rmse_m),
                                 "error": a.error})
    atomic_write_bytes(path, buf.getvalue().encode())
