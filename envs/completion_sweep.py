"""How good must completed depth be for a grasp to succeed? The degraded-oracle sweep (docs/completion_sweep.md).

``run_sweep(SweepConfig(...), work_dir)`` runs the paper's protocol (experiments of 7–8 novel
objects; grasp until the table is clear or one object has failed 3 times) for every point of a
ladder of degraded oracles (``grasping.degraded``: ground truth with a glass bias, correlated
glass noise, or phantom points off the glass, each at several levels), the oracle itself, and the
reference depth sources (raw, inpaint, DFNet) on the same scene seeds. Each point runs experiments
from the one seed stream (``TrialsOptions.experiment_seeds``: experiment i's scene is the same for
every point) until it has ``min_attempts`` attempts and at least ``min_experiments`` experiments,
so every point has enough attempts for a readable interval and a point that fails fast does not
pay for scenes it does not need; the first ``min_experiments`` scenes are common to all points.

Every attempt records the glass RMSE of the planner's depth and the share of its cloud more than
3 cm in front of the true surface, so each point (the references included) sits at its measured
coordinates on both axes. Ground-truth sources use the ``ideal`` camera and skip the RGB render
(they read neither), the raw and inpaint references the D435 model without RGB, DFNet both.

**Resumable**: each point's experiments are written to ``work_dir/points/<point>.json`` after
every experiment; a killed sweep run again with the same settings continues from the experiments
it has (the scenes and the seeds of an experiment do not depend on the ones before it).
:mod:`envs.sweep_report` turns the points into the table, the JSON, the plot and the findings.
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.backends import SIM_IMAGE_SIZE
from envs.processes import in_processes
from envs.run_trials import TrialsOptions, make_trials_backend
from grasping.degraded import DegradedConfig
from grasping.depth_sources import spec_uses_ground_truth, spec_uses_sensor
from grasping.pipeline import GraspPipeline, MissingWeightsError, check_planner_options
from grasping.trials import ExperimentRecord, TrialConfig, experiment_from_dict, run_experiment, total
from transcg.io import atomic_write_json

#: The error kinds of the ladder and the DegradedConfig field each one sets.
KINDS = {"bias": "bias_m", "noise": "noise_sigma_m", "phantom": "phantom_fraction"}


@dataclass(frozen=True)
class SweepConfig:
    """The ladder and the protocol of a sweep.

    Attributes:
        bias_m: glass bias levels, metres towards the camera along the ray.
        noise_sigma_m, noise_corr_px: glass noise levels (σ, metres) and their correlation length (px).
        phantom_fraction: levels of the share of off-glass pixels made phantoms (4–10 cm in front).
        references: the depth sources placed on the axes at their measured values.
        min_attempts, min_experiments, max_experiments: a point runs experiments until it has
            ``min_attempts`` attempts and ``min_experiments`` experiments, at most ``max_experiments``.
        num_objects, seed, engine, quality, camera, image_size, dfnet_weights: as ``TrialsOptions``
            (``camera`` is the references' sensor; ground-truth sources use the ideal camera).
    """

    bias_m: tuple = (0.01, 0.02, 0.03, 0.04, 0.07)
    noise_sigma_m: tuple = (0.01, 0.02, 0.03, 0.04, 0.06)
    noise_corr_px: float = 8.0
    phantom_fraction: tuple = (0.01, 0.03, 0.1, 0.3)
    references: tuple = ("raw", "inpaint", "dfnet")
    min_attempts: int = 30
    min_experiments: int = 2
    max_experiments: int = 12
    num_objects: int | tuple = (7, 8)
    seed: int = 0
    engine: str = "mujoco"
    quality: str = "preview"
    camera: str = "d435"
    image_size: tuple = SIM_IMAGE_SIZE
    dfnet_weights: str | None = None
    #: PipelineConfig overrides of every point's grasp selection (``TrialsOptions.planner``)
    planner: dict = field(default_factory=dict)
    #: ``TrialsOptions.guarded_retry_m`` of every point (None: one close)
    guarded_retry_m: float | None = None

    def __post_init__(self) -> None:
        check_planner_options(self.planner)
        if self.min_attempts < 1 or self.min_experiments < 1 or self.max_experiments < self.min_experiments:
            raise ValueError(f"SweepConfig needs min_attempts >= 1 and 1 <= min_experiments <= max_experiments, got "
                             f"{self.min_attempts}, {self.min_experiments}, {self.max_experiments}")
        for name in ("bias_m", "noise_sigma_m", "phantom_fraction"):
            if any(v <= 0 for v in getattr(self, name)):
                raise ValueError(f"SweepConfig.{name} levels must be > 0 (level 0 is the oracle), got "
                                 f"{getattr(self, name)}")
        for spec in self.references:
            if spec_uses_ground_truth(spec):
                raise ValueError(f"SweepConfig.references are the non-oracle sources, got {spec!r}")

    def points(self) -> list[SweepPoint]:
        """The oracle, every level of every kind, then the references."""
        out = [SweepPoint("oracle", 0.0, "gt")]
        for kind, field_name in KINDS.items():
            for level in getattr(self, field_name):
                extra = {"noise_corr_px": self.noise_corr_px} if kind == "noise" else {}
                out.append(SweepPoint(kind, float(level), DegradedConfig(**{field_name: float(level), **extra}).spec()))
        return out + [SweepPoint("reference", 0.0, spec) for spec in self.references]

    def protocol(self) -> dict:
        """What a point's results depend on (checked when a sweep is resumed)."""
        keys = ("num_objects", "seed", "engine", "quality", "camera", "image_size", "dfnet_weights")
        protocol = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items() if k in keys}
        # sweeps older than the planner options had neither key: the defaults add none
        if self.planner:
            protocol["planner"] = dict(self.planner)
        if self.guarded_retry_m is not None:
            protocol["guarded_retry_m"] = self.guarded_retry_m
        return protocol


@dataclass(frozen=True)
class SweepPoint:
    """One depth source of the sweep: ``kind`` (oracle, bias, noise, phantom, reference), its
    ``level`` (metres or a fraction; 0 for the oracle and the references) and its depth ``spec``."""

    kind: str
    level: float
    spec: str

    @property
    def slug(self) -> str:
        """A file name for the point."""
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.spec)


@dataclass(frozen=True)
class PointResult:
    """A point's experiments (empty and ``skipped`` set when its source could not run)."""

    point: SweepPoint
    experiments: tuple = ()
    camera: str = ""
    wall_s: float = 0.0
    skipped: str = ""
    complete: bool = True

    @property
    def totals(self) -> dict | None:
        return total(self.experiments) if self.experiments else None


def point_options(point: SweepPoint, config: SweepConfig) -> TrialsOptions:
    """The trials options of a point: the cheapest camera that gives its source what it reads."""
    camera = config.camera if spec_uses_sensor(point.spec) else "ideal"
    return TrialsOptions(experiments=config.max_experiments, num_objects=config.num_objects, seed=config.seed,
                         depths=(point.spec,), engine=config.engine, camera=camera, quality=config.quality,
                         image_size=tuple(config.image_size), dfnet_weights=config.dfnet_weights,
                         planner=dict(config.planner),
                         guarded_retry_m=config.guarded_retry_m,
                         network_rgb=False)  # every pixel, as the sweep's points so far (a resume mixes no two)


def is_done(experiments, config: SweepConfig) -> bool:
    """Whether a point has enough: ``min_attempts`` and ``min_experiments``, or ``max_experiments``."""
    n = len(experiments)
    attempts = sum(len(e.attempts) for e in experiments)
    return n >= config.max_experiments or (n >= config.min_experiments and attempts >= config.min_attempts)


def run_point(point: SweepPoint, config: SweepConfig, work_dir) -> PointResult:
    """Run (or resume) one point; its experiments are saved after each one (module docstring)."""
    path = Path(work_dir) / "points" / f"{point.slug}.json"
    opts = point_options(point, config)
    experiments, wall = _load_point(path, point, config)
    if is_done(experiments, config):
        return PointResult(point, tuple(experiments), opts.camera, wall)
    try:
        pipeline = GraspPipeline(opts.pipeline_config(point.spec))
    except MissingWeightsError as err:
        return PointResult(point, camera=opts.camera, skipped=str(err))
    seeds = opts.experiment_seeds()
    with make_trials_backend(opts) as backend:
        pipeline.reachable = getattr(backend, "reachable", None)
        while not is_done(experiments, config):
            start, index = time.perf_counter(), len(experiments)
            backend.reset(seeds[index])
            pipeline.reseed(seeds[index])
            extra = backend.describe() if hasattr(backend, "describe") else {}
            experiments.append(run_experiment(backend, pipeline, index, seeds[index], TrialConfig(), extra=extra))
            wall += time.perf_counter() - start
            _save_point(path, point, config, experiments, wall)
    return PointResult(point, tuple(experiments), opts.camera, round(wall, 1))


def _save_point(path: Path, point: SweepPoint, config: SweepConfig, experiments, wall_s: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"point": dataclasses.asdict(point), "protocol": config.protocol(),
                             "wall_s": round(wall_s, 1), "experiments": [e.to_dict() for e in experiments]})


def _load_point(path: Path, point: SweepPoint, config: SweepConfig) -> tuple[list[ExperimentRecord], float]:
    if not path.is_file():
        return [], 0.0
    try:
        data = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path} is not a sweep point's JSON ({err}); delete it to rerun the point") from None
    if data.get("protocol") != config.protocol() or data.get("point", {}).get("spec") != point.spec:
        raise ValueError(f"{path} holds a point of another sweep (protocol {data.get('protocol')}); use another "
                         f"--work-dir or delete it")
    return [experiment_from_dict(e) for e in data["experiments"]], float(data.get("wall_s", 0.0))


def load_sweep(config: SweepConfig, work_dir) -> list[PointResult]:
    """The points ``work_dir`` holds so far, without running anything (``complete`` False for a
    point that has not reached its attempts yet; points with no experiment are left out)."""
    out = []
    for point in config.points():
        experiments, wall = _load_point(Path(work_dir) / "points" / f"{point.slug}.json", point, config)
        if experiments:
            out.append(PointResult(point, tuple(experiments), point_options(point, config).camera, round(wall, 1),
                                   complete=is_done(experiments, config)))
    return out


def run_sweep(config: SweepConfig, work_dir, workers: int = 1, points=None, first=()) -> list[PointResult]:
    """Every point of ``config`` (or ``points``), resumed from ``work_dir``, in ``workers`` processes.

    The points run in the order of :func:`run_order`: the oracle, then the ladders level by level
    from the smallest error up (the kinds interleaved), then the references, so that a sweep
    stopped early still has every kind's curve from the oracle up; ``--report-only`` writes it.
    The specs in ``first`` run before all others, in their order.
    """
    todo = list(points if points is not None else config.points())
    unknown = [s for s in first if s not in {p.spec for p in todo}]
    if unknown:
        raise ValueError(f"--first: {unknown} are not points of this sweep ({', '.join(p.spec for p in todo)})")
    order = run_order(todo)
    ahead = [next(i for i in order if todo[i].spec == s) for s in first]
    order = ahead + [i for i in order if i not in ahead]
    done = in_processes(run_point, [(todo[i], config, str(work_dir)) for i in order], workers)
    results = [None] * len(todo)
    for i, result in zip(order, done):
        results[i] = result
    return results


def run_order(points) -> list[int]:
    """Indices of ``points`` in running order (see :func:`run_sweep`)."""
    rank = {}
    for i, p in enumerate(points):
        same = sorted(q.level for q in points if q.kind == p.kind)
        rank[i] = same.index(p.level)
    group = {"oracle": 0, "reference": 2}
    return sorted(range(len(points)), key=lambda i: (group.get(points[i].kind, 1), rank[i]))
