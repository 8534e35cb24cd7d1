"""Run the paper's grasping trials on a backend and compare depth sources on identical scenes.

``run_trials(TrialsOptions(...))`` -> ``{run label: [ExperimentRecord, ...]}``; one run per depth
source, each over the same experiment seeds (so the same scenes and, in simulation, the same
physics up to the grasps the pipelines choose). ``scripts/grasp_trials.py`` is its command line.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from envs.backends import SIM_IMAGE_SIZE, backend_from_options
from envs.attempt_strips import save_attempt_strip
from envs.processes import freeze_heap, frozen_heap, thaw_heap
from envs.rerun_log import Recording
from envs.rerun_trials import TrialRecorder
from grasping.depth_sources import check_depth_spec, spec_rgb_grid, spec_uses_ground_truth, spec_uses_rgb
from grasping.pipeline import DETECTORS, GraspPipeline, PipelineConfig, check_planner_options
from grasping.execute import ExecuteConfig
from grasping.grasp_group import Grasp
from grasping.trials import ExperimentRecord, TrialConfig, run_experiment


def parse_count(text: str) -> int | tuple[int, int]:
    """``"8"`` -> 8, ``"7-8"`` -> (7, 8) (inclusive range)."""
    parts = str(text).split("-")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        raise ValueError(f"--objects must be N or LO-HI (e.g. 7-8), got {text!r}") from None
    if len(values) == 1:
        return values[0]
    if len(values) != 2 or values[0] > values[1]:
        raise ValueError(f"--objects must be N or LO-HI with LO <= HI, got {text!r}")
    return values[0], values[1]


@dataclass(frozen=True)
class TrialsOptions:
    """Everything one trials run needs (the command-line flags of ``scripts/grasp_trials.py``)."""

    experiments: int = 5
    num_objects: int | tuple = (7, 8)
    seed: int = 0
    depths: tuple = ("inpaint",)
    detector: str = "analytic"
    backend: str = "sim"
    engine: str = "mujoco"
    camera: str = "d435"
    quality: str = "preview"
    image_size: tuple = SIM_IMAGE_SIZE
    split: str = "test"
    objects_dir: str | None = None
    mesh_scale: float | None = None
    real_config: str | None = None
    execute: bool = False
    dfnet_weights: str | None = None
    detector_weights: str | None = None
    strip_dir: str | None = None
    rerun: str | None = None  # a .rrd file: every attempt in one Rerun recording (envs/rerun_trials.py)
    max_failures: int = 3
    drop_xyz: tuple | None = None
    home_joints: tuple | None = None
    tracker_pose: tuple | None = None
    on_plugin_error: str = "continue"  # a plug-in's failure: record it and go on, or "stop" that source's run
    device: str | None = None  # torch device of DFNet, the learned detector and plug-ins (None: their defaults)
    #: sim: capture a black RGB instead of rendering it, where nothing looks at it (no depth source
    #: reads it, no strips, no Rerun recording); None (the default): wherever that holds; False:
    #: always render (the attempts are the same either way)
    skip_rgb: bool | None = None
    #: PipelineConfig overrides of the grasp selection (``grasping.pipeline.PLANNER_OPTIONS``, e.g.
    #: ``{"ray_approach_max_deg": 30}``); {}: Table V's planner
    planner: dict = field(default_factory=dict)
    #: sim: after a close on nothing, a guarded retry up to this much deeper (``ExecuteConfig.guarded_retry_m``); None: Table V's
    guarded_retry_m: float | None = None
    #: sim: approach as a guarded move that stops at this contact force (N) and closes there
    #: (``ExecuteConfig.guarded_approach_n``); None: Table V's
    guarded_approach_n: float | None = None
    #: sim, with the guarded approach: stopped on one finger, move over this far and approach again
    #: (``ExecuteConfig.guarded_recenter_m``); None: Table V's
    guarded_recenter_m: float | None = None
    #: sim: render every capture, even of a scene the last attempt left still (default: keep the renders,
    #: draw new sensor noise; ``SimBackendConfig.reuse_still_m``)
    render_every_capture: bool = False
    #: sim: path-trace the RGB only at the pixels the DFNet sources read (their nearest resize to
    #: the working size: a third of the RGB's time at 640×360; ``SimBackendConfig.rgb_grid``;
    #: docs/trials.md#where-an-attempts-time-goes). None (the default): wherever it can, i.e. on the
    #: sim backend, without strips or a Rerun recording (which show the image) and when every
    #: RGB-reading source reads it through one nearest resize; True: required (refused elsewhere);
    #: False: every pixel.
    network_rgb: bool | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.experiments < 1:
            raise ValueError(f"experiments must be >= 1, got {self.experiments}")
        self.trial_config()  # raises for a bad max_failures or on_plugin_error
        if not self.depths:
            raise ValueError("depths must name at least one depth source")
        for spec in self.depths:
            check_depth_spec(spec)
        if self.detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {self.detector!r}")
        check_planner_options(self.planner)
        if self.render_every_capture and self.backend != "sim":
            raise ValueError("--render-every-capture applies to the sim backend (a real camera always captures)")
        for flag, name in (("--guarded-retry", "guarded_retry_m"), ("--guarded-approach", "guarded_approach_n"),
                           ("--guarded-recenter", "guarded_recenter_m")):
            if getattr(self, name) is not None and self.backend != "sim":
                raise ValueError(f"{flag} needs the sim backend (the real arm offers no guarded move yet)")
        ExecuteConfig(guarded_retry_m=self.guarded_retry_m, guarded_approach_n=self.guarded_approach_n,
                      guarded_recenter_m=self.guarded_recenter_m)  # validates them together
        if self.skip_rgb and not self._nothing_looks_at_rgb():
            raise ValueError(f"skip_rgb needs the sim backend, no strips or Rerun recording and depth sources that "
                             f"never look at the RGB (raw, inpaint, gt, degraded), got {self.depths}")
        if self.network_rgb:
            self.rgb_grid()  # raises unless every source that reads the RGB reads it on one grid
        oracles = [d for d in self.depths if spec_uses_ground_truth(d)]
        if self.backend == "real" and oracles:
            raise ValueError(f"--depth {oracles[0]} needs simulated ground truth; not available with --backend real")
        if self.backend == "real" and self.real_config is None:
            raise ValueError("--backend real needs --real-config PATH (see envs/real/config.py)")
        if self.execute and self.backend != "real":
            raise ValueError("--execute applies to --backend real only")
        if self.backend != "real" and (self.home_joints is not None or self.tracker_pose is not None):
            raise ValueError("--home-joints and --tracker-pose apply to --backend real only")
        for name, n in (("drop_xyz", 3), ("home_joints", 6), ("tracker_pose", 16)):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"--{name.replace('_', '-')} needs {n} numbers, got {len(value)}")

    def _nothing_looks_at_rgb(self) -> bool:
        return (self.backend == "sim" and self.strip_dir is None and self.rerun is None
                and not any(spec_uses_rgb(d) for d in self.depths))

    def renders_rgb(self) -> bool:
        """Whether the sim capture renders the RGB (``skip_rgb``)."""
        return self.skip_rgb is False or not self._nothing_looks_at_rgb()

    def rgb_grid(self) -> tuple[int, int] | None:
        """The sim camera's ``rgb_grid``: the one grid every RGB-reading depth source reads
        (``grasping.depth_sources.spec_rgb_grid``) where ``network_rgb`` applies, else ``None``
        (every pixel)."""
        if self.network_rgb is False:
            return None
        required = self.network_rgb is True
        if self.backend != "sim":
            if required:
                raise ValueError("--network-rgb applies to the sim backend (a real camera gives every pixel)")
            return None
        if not required and (self.strip_dir is not None or self.rerun is not None):
            return None  # the images are looked at: every pixel
        readers = [d for d in self.depths if spec_uses_rgb(d)]
        grids = {spec_rgb_grid(d) for d in readers}
        if None in grids or len(grids) > 1:
            if required:
                raise ValueError(f"--network-rgb needs every depth source that reads the RGB to read it through "
                                 f"one nearest resize (dfnet, dfnet_paper), got {readers}")
            return None
        return grids.pop() if grids else None

    def pipeline_config(self, depth: str) -> PipelineConfig:
        """The grasp pipeline's settings for the depth source ``depth``."""
        return PipelineConfig(depth=depth, detector=self.detector, dfnet_weights=self.dfnet_weights,
                              detector_weights=self.detector_weights, device=self.device, **self.planner)

    def trial_config(self) -> TrialConfig:
        """The protocol's parameters."""
        return TrialConfig(self.max_failures, on_plugin_error=self.on_plugin_error)

    def experiment_seeds(self) -> list[int]:
        """One scene seed per experiment, the same for every depth source; experiment i's seed
        does not depend on how many experiments are run (the draws are a prefix of one stream)."""
        return [int(s) for s in np.random.default_rng(self.seed).integers(0, 2**31 - 1, self.experiments)]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def make_trials_backend(opts: TrialsOptions):
    """The sim or real backend for ``opts`` (cluttered scenes of ``opts.num_objects`` objects)."""
    if opts.backend == "real":
        tracker = None if opts.tracker_pose is None else np.asarray(opts.tracker_pose, dtype=np.float64).reshape(4, 4)
        return backend_from_options("real", real_config=opts.real_config, execute=opts.execute,
                                    preshape_margin_m=opts.planner.get("preshape_margin_m"),
                                    num_objects=opts.num_objects, drop_xyz=opts.drop_xyz,
                                    home_joints=opts.home_joints, T_world_tracker=tracker)[0]
    return backend_from_options(opts.backend, engine=opts.engine, camera=opts.camera, quality=opts.quality,
                                image_size=tuple(opts.image_size), scene_type="cluttered", split=opts.split,
                                num_objects=opts.num_objects, objects_dir=opts.objects_dir, mesh_scale=opts.mesh_scale,
                                drop_xyz=opts.drop_xyz, render_rgb=opts.renders_rgb(), rgb_grid=opts.rgb_grid(),
                                guarded_retry_m=opts.guarded_retry_m, guarded_approach_n=opts.guarded_approach_n,
                                guarded_recenter_m=opts.guarded_recenter_m,
                                preshape_margin_m=opts.planner.get("preshape_margin_m"),
                                **({"reuse_still_m": None} if opts.render_every_capture else {}))[0]


def run_trials(opts: TrialsOptions, backend=None, progress: bool = True,
               prompt: Callable[[str], None] | None = None, workers: int = 1) -> dict[str, list[ExperimentRecord]]:
    """Run every depth source over the same experiments.

    Args:
        opts: the options.
        backend: a ready backend (default: built from ``opts`` and closed at the end; a real
            one stops the arm when anything raises, Ctrl-C included).
        progress: show a tqdm bar (attempts) per run; with ``workers`` > 1, one of experiments.
        prompt: called before each real experiment with a message for the operator (e.g. ``input``).
        workers: run the experiments (one job per depth source and seed) in this many processes
            (:func:`run_in_processes`: simulation only, no ``backend`` given); the same records.

    Raises:
        grasping.pipeline.MissingWeightsError: before any motion, when dfnet/learned weights are missing.
        ValueError: ``workers`` > 1 with a given backend, the real backend or a Rerun recording.
    """
    if workers > 1:
        if backend is not None:
            raise ValueError("workers > 1 builds a backend per process; pass no backend")
        return run_in_processes([opts], workers, progress)[0]
    # opened first: without the viz extra, --rerun fails before anything is loaded
    with _recording(opts) as rec:
        # built once per depth source (weights loaded once), before the backend moves anything: a
        # missing weights file fails here
        pipelines = {d: GraspPipeline(opts.pipeline_config(d)) for d in opts.depths}
        with contextlib.ExitStack() as stack:
            if backend is None:  # the real backend stops the arm if anything raises
                backend = stack.enter_context(make_trials_backend(opts))
            stack.enter_context(frozen_heap())  # after the set-up, before the first scene is loaded
            return {d: _run_one(opts, backend, p, progress, prompt, rec) for d, p in pipelines.items()}


def _recording(opts: TrialsOptions):
    """The run's Rerun recording (``opts.rerun``), or a no-op context without one."""
    return contextlib.nullcontext() if opts.rerun is None else Recording(opts.rerun)


def run_in_processes(runs: list[TrialsOptions], workers: int,
                     progress: bool = True) -> list[dict[str, list[ExperimentRecord]]]:
    """``[run_trials(run) for run in runs]``, experiment by experiment in ``workers`` processes.

    Each job is one experiment of one depth source, on a backend and pipeline of its own (about
    1 s to build). An experiment's seed alone fixes its scene, frames and physics
    (``SimBackend.reset``), so the records are those of the serial run apart from their wall times;
    the jobs of depth sources that look at the RGB (a network's: its capture renders it, and it
    makes more attempts) start first, so that the processes end together.

    Raises:
        ValueError: a run on the real backend (one arm) or into a Rerun recording (one file).
        grasping.pipeline.MissingWeightsError: before any process starts.
    """
    from envs.processes import in_processes

    for run in runs:
        if run.backend != "sim" or run.rerun is not None:
            raise ValueError("--workers > 1 splits simulated trials without --rerun into processes; "
                             "use --workers 1 for the real backend or a Rerun recording")
        for depth in run.depths:
            GraspPipeline(run.pipeline_config(depth))  # a missing weights file fails here, before any process
    jobs = [(r, depth, i) for r, run in enumerate(runs) for depth in run.depths for i in range(run.experiments)]
    jobs.sort(key=lambda job: not spec_uses_rgb(job[1]))  # stable: the others keep their order
    try:
        done = in_processes(_one_experiment, [(runs[r], depth, i) for r, depth, i in jobs], workers,
                            desc="experiments" if progress else None)
    finally:
        _drop_last_job()  # with one worker the jobs ran here: do not keep their backend alive
    results = [{depth: [] for depth in run.depths} for run in runs]
    for (r, depth, _), record in zip(jobs, done):
        results[r][depth].append(record)
    return [{depth: _until_stop(sorted(records, key=lambda e: e.index)) for depth, records in result.items()}
            for result in results]


#: The backend and pipeline of a worker process's last job, with the run they were built for.
_last_job: dict = {}


def _one_experiment(opts: TrialsOptions, depth: str, index: int) -> ExperimentRecord:
    """Experiment ``index`` of ``opts``' run of ``depth``, in a worker process.

    The process keeps its last job's backend and pipeline and reuses them for the next job of the
    same run and depth source, as the serial run reuses them from one experiment to the next
    (``reset`` and ``reseed`` start each experiment afresh). That saves building a backend (about
    1 s) and, for DFNet, its int8 graph (about 3 s) per job.
    """
    key = (json.dumps({k: v for k, v in opts.to_dict().items() if k not in ("seed", "experiments")},
                      sort_keys=True, default=repr), depth)
    if _last_job.get("key") != key:
        _drop_last_job()
        _last_job.update(key=key, pipeline=GraspPipeline(opts.pipeline_config(depth)),
                         backend=make_trials_backend(opts).__enter__())
        freeze_heap()  # the job's set-up is done (envs.processes.freeze_heap); thawed when it is dropped
    try:
        return _run_one(opts, _last_job["backend"], _last_job["pipeline"], False, None, indices=(index,))[0]
    except BaseException:
        _drop_last_job()  # a failed experiment may leave the backend in any state
        raise


def _drop_last_job() -> None:
    backend = _last_job.pop("backend", None)
    if backend is not None:
        thaw_heap()
    _last_job.clear()
    if backend is not None:
        backend.__exit__(None, None, None)


def _until_stop(records: list[ExperimentRecord]) -> list[ExperimentRecord]:
    """The records a serial run keeps: up to the first that ended on ``--on-plugin-error stop``."""
    for k, record in enumerate(records):
        if record.end_reason == "plugin_error":
            return records[:k + 1]
    return records


def _run_one(opts, backend, pipeline: GraspPipeline, progress: bool, prompt, rec=None,
             indices=None) -> list[ExperimentRecord]:
    from tqdm import tqdm

    label = f"{pipeline.config.depth}/{pipeline.config.detector}"
    bar = tqdm(desc=f"trials {label}", unit="attempt", disable=not progress, file=sys.stderr)
    pipeline.reachable = getattr(backend, "reachable", None)
    recorder = None if rec is None else TrialRecorder(rec, pipeline.config.depth, backend, pipeline)
    on_attempt = _attempt_hook(bar, opts, label, pipeline, recorder)
    records = []
    try:
        for index, seed in enumerate(opts.experiment_seeds()):
            if indices is not None and index not in indices:
                continue
            if prompt is not None and opts.backend == "real":
                prompt(f"experiment {index + 1}/{opts.experiments}: place the objects, then press Enter")
            start = time.perf_counter()
            backend.reset(seed)
            pipeline.reseed(seed)
            if recorder is not None:
                recorder.start_experiment(index, seed)
            record = run_experiment(backend, pipeline, index, seed, opts.trial_config(), on_attempt,
                                    extra=_describe(backend), on_plan=None if recorder is None else recorder.on_plan)
            # the experiment's wall time, its scene's build and settle included (seconds)
            records.append(dataclasses.replace(record, extra={**record.extra,
                                                              "wall_s": round(time.perf_counter() - start, 2)}))
            bar.set_postfix(experiments=len(records))
            if records[-1].end_reason == "plugin_error":  # --on-plugin-error stop: this source's run ends here
                break
    finally:
        bar.close()
        if recorder is not None:
            recorder.detach()
    return records


def _describe(backend) -> dict:
    return backend.describe() if hasattr(backend, "describe") else {}


def _attempt_hook(bar, opts: TrialsOptions, label: str, pipeline: GraspPipeline, recorder=None):
    def hook(record, frame) -> None:
        bar.update(1)
        bar.set_postfix(kind=record.kind)
        if recorder is not None:
            recorder.on_attempt(record, frame)
        if opts.strip_dir is not None and record.grasp:  # a plugin_error attempt has no grasp to draw
            name = f"{label.replace('/', '-')}_exp{record.experiment + 1:02d}_att{record.attempt:02d}_{record.kind}.png"
            save_attempt_strip(Path(opts.strip_dir) / name, frame, pipeline.last.get("depth_m"),
                               Grasp.from_row(record.grasp), record)
    return hook
