#!/usr/bin/env python
"""Where a simulated grasp attempt spends its time: the stage breakdown of the Table V protocol.

    python scripts/bench_trials.py [--experiments 1] [--num-objects 3] [--depth inpaint]
                                   [--camera d435] [--quality preview] [--engine mujoco] [--seed 0]
                                   [--render-every-capture] [--[no-]network-rgb]

Runs the trials' protocol (``grasping.trials.run_experiment`` on the sim backend, as
``scripts/grasp_trials.py`` does) with a clock around each stage: the scene build of an
experiment (``reset``), the camera's capture (its RGB, ground truth and depth-sensor stages), the
planning (depth source, cloud, detector, selection) and the motion and physics of the attempt.
Wall-clock and process CPU seconds (all threads of this process: on a shared machine the CPU
time is the steadier figure) per attempt; prints a table, then one JSON line. A capture of a
scene the last attempt did not move keeps the previous renders (``SimBackendConfig.reuse_still_m``);
``--render-every-capture`` renders each one, for the ratio. As in the trials, the DFNet rows
path-trace only the RGB pixels the network reads (``TrialsOptions.network_rgb``);
``--no-network-rgb`` renders every pixel.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import defaultdict

from transcg.cli import cli_errors, image_size, positive_int

os.environ.setdefault("MUJOCO_GL", "egl")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        flags = open("/proc/cpuinfo").read()
        isa = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
        return f"{names[0]}, {isa}, {os.cpu_count()} cores" if names else platform.processor()
    except OSError:
        return platform.processor() or "unknown"


class StageClock:
    """Wall and process-CPU seconds summed per stage name."""

    def __init__(self):
        self.wall, self.cpu = defaultdict(float), defaultdict(float)
        self.captures = self.reused = 0

    def wrap(self, stage: str, fn):
        def timed(*args, **kwargs):
            w, c = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.wall[stage] += time.perf_counter() - w
                self.cpu[stage] += time.process_time() - c
        return timed


class _TimedPolicy:
    """The pipeline as a policy, timed; ``last`` is the pipeline's (run_experiment records it)."""

    def __init__(self, pipeline, clock: StageClock):
        self._pipeline, self._call = pipeline, clock.wrap("planning", pipeline)

    @property
    def last(self):
        return self._pipeline.last

    def __call__(self, frame):
        return self._call(frame)


def _instrument_capture(camera, clock: StageClock) -> None:
    """Time the SceneCapture's calls and add its own stage timings (capture.rgb, .sensor, ...)."""
    inner = camera.capture

    def capture(*args, **kwargs):
        w, c = time.perf_counter(), time.process_time()
        view = inner(*args, **kwargs)
        clock.wall["capture"] += time.perf_counter() - w
        clock.cpu["capture"] += time.process_time() - c
        for stage, secs in view.timings_s.items():
            clock.wall[f"capture.{stage}"] += secs
        clock.captures += 1
        clock.reused += view.reused
        return view

    camera.capture = capture


def run(args) -> dict:
    from envs.processes import frozen_heap
    from envs.run_trials import TrialsOptions, make_trials_backend
    from grasping.pipeline import GraspPipeline, PipelineConfig
    from grasping.trials import run_experiment

    opts = TrialsOptions(experiments=args.experiments, num_objects=args.num_objects, seed=args.seed,
                         depths=(args.depth,), camera=args.camera, quality=args.quality, engine=args.engine,
                         image_size=tuple(args.image_size), render_every_capture=args.render_every_capture,
                         network_rgb=args.network_rgb)
    clock = StageClock()
    pipeline = GraspPipeline(PipelineConfig(depth=args.depth, detector=opts.detector))
    attempts, start = 0, time.perf_counter()
    with make_trials_backend(opts) as backend:
        _instrument_capture(backend.camera, clock)
        backend.attempt = clock.wrap("motion_physics", backend.attempt)
        pipeline.reachable = getattr(backend, "reachable", None)
        policy = _TimedPolicy(pipeline, clock)
        with frozen_heap():  # as envs.run_trials runs them
            for index, seed in enumerate(opts.experiment_seeds()):
                clock.wrap("scene_build", backend.reset)(seed)
                pipeline.reseed(seed)
                attempts += len(run_experiment(backend, policy, index, seed, opts.trial_config()).attempts)
    wall = time.perf_counter() - start
    n = max(attempts, 1)
    return {"cpu": _cpu_model(), "load_avg_1min": round(os.getloadavg()[0], 1), "attempts": attempts,
            "captures": clock.captures, "captures_reused": clock.reused,
            "wall_s": round(wall, 1), "per_attempt_wall_s": {k: round(v / n, 3) for k, v in sorted(clock.wall.items())},
            "per_attempt_cpu_s": {k: round(v / n, 3) for k, v in sorted(clock.cpu.items())},
            "config": {"camera": args.camera, "quality": args.quality, "engine": args.engine, "depth": args.depth,
                       "image_size": list(args.image_size), "num_objects": args.num_objects,
                       "experiments": args.experiments, "seed": args.seed,
                       "render_every_capture": args.render_every_capture, "network_rgb": opts.rgb_grid() is not None}}


@cli_errors
def main(argv=None) -> dict:
    from envs.backends import SIM_IMAGE_SIZE
    from envs.run_trials import parse_count

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiments", type=positive_int, default=1)
    p.add_argument("--num-objects", type=parse_count, default=3, help="K or LO-HI objects per experiment")
    p.add_argument("--depth", default="inpaint", help="depth source (as grasp_trials.py --depth, one)")
    p.add_argument("--camera", default="d435", choices=["d435", "l515", "ideal"])
    p.add_argument("--quality", default="preview", choices=["default", "preview"])
    p.add_argument("--engine", default="mujoco", choices=["mujoco", "pybullet"])
    p.add_argument("--image-size", type=image_size, default=SIM_IMAGE_SIZE)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--render-every-capture", action="store_true",
                   help="render every capture, even of a scene the last attempt did not move (the old capture)")
    p.add_argument("--network-rgb", action=argparse.BooleanOptionalAction, default=None,
                   help="path-trace only the RGB pixels DFNet reads (its nearest resize to 320x240); "
                   "--no-network-rgb: every pixel; default: as grasp_trials.py, the grid where it applies")
    result = run(p.parse_args(argv))
    print(f"{result['attempts']} attempts, {result['captures']} captures ({result['captures_reused']} of a still "
          f"scene), {result['wall_s']} s wall, load {result['load_avg_1min']} ({result['cpu']})")
    print(f"{'stage':<24} {'wall s/attempt':>15} {'cpu s/attempt':>14}")
    for stage, secs in result["per_attempt_wall_s"].items():
        cpu = result["per_attempt_cpu_s"].get(stage)
        print(f"{stage:<24} {secs:>15.3f} {'' if cpu is None else f'{cpu:>14.3f}'}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
