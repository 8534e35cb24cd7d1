"""What recording a trial in Rerun costs: the same tiny trial with and without ``--rerun``, alternating.

    python scripts/bench_rerun.py                  # 3 pairs of 1 experiment, 2 objects, ideal camera, 320×180, gt
    python scripts/bench_rerun.py --repeats 5 --camera d435 --image-size 640x360

Per run: wall time, the process's CPU time, and the time spent inside the recorder's calls
(``envs.rerun_trials.TrialRecorder``; the SDK encodes and writes in its own threads, counted in the
CPU time). On a shared machine the whole-run timings vary more than the recording costs; the
time inside the recorder is the steadier figure. The last line is one JSON object with the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

from transcg.cli import cli_errors, image_size, positive_int

os.environ.setdefault("MUJOCO_GL", "egl")


def _timed_recorder(counter: dict) -> None:
    """Count the wall time of every TrialRecorder hook into ``counter["s"]``."""
    import envs.rerun_trials as rt

    for name in ("start_experiment", "on_plan", "arm_sample", "on_attempt", "detach"):
        fn = getattr(rt.TrialRecorder, name)

        def timed(*args, _fn=fn, **kwargs):
            start = time.perf_counter()
            try:
                return _fn(*args, **kwargs)
            finally:
                counter["s"] += time.perf_counter() - start

        setattr(rt.TrialRecorder, name, timed)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


@cli_errors
def main(argv=None) -> dict:
    from envs.run_trials import TrialsOptions, run_trials

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=positive_int, default=3, help="pairs of runs (default 3)")
    p.add_argument("--camera", default="ideal", choices=("d435", "l515", "ideal"))
    p.add_argument("--image-size", type=image_size, default=(320, 180))
    p.add_argument("--num-objects", type=positive_int, default=2)
    p.add_argument("--depth", default="gt")
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args(argv)
    counter = {"s": 0.0}
    _timed_recorder(counter)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for rerun in (False, True):
                counter["s"] = 0.0
                opts = TrialsOptions(experiments=1, num_objects=args.num_objects, seed=args.seed, depths=(args.depth,),
                                     camera=args.camera, image_size=args.image_size,
                                     rerun=str(Path(tmp) / f"run{i}.rrd") if rerun else None)
                wall0, cpu0 = time.perf_counter(), _cpu_s()
                runs = run_trials(opts, progress=False)
                wall, cpu = time.perf_counter() - wall0, _cpu_s() - cpu0
                size = (Path(tmp) / f"run{i}.rrd").stat().st_size if rerun else 0
                attempts = sum(len(e.attempts) for exps in runs.values() for e in exps)
                rows.append({"rerun": rerun, "wall_s": wall, "cpu_s": cpu, "recorder_s": counter["s"],
                             "attempts": attempts, "rrd_mb": size / 1e6})
                print(f"{'--rerun' if rerun else 'plain  '}  wall {wall:6.1f} s  cpu {cpu:6.1f} s  in recorder "
                      f"{counter['s']:6.2f} s  attempts {attempts}  rrd {size / 1e6:5.1f} MB", flush=True)
    med = lambda key, rec: statistics.median(r[key] for r in rows if r["rerun"] == rec)  # noqa: E731
    summary = {"plain_wall_s": med("wall_s", False), "rerun_wall_s": med("wall_s", True),
               "plain_cpu_s": med("cpu_s", False), "rerun_cpu_s": med("cpu_s", True),
               "recorder_s": med("recorder_s", True), "rrd_mb": med("rrd_mb", True),
               "recorder_share_of_wall": med("recorder_s", True) / med("wall_s", True), "runs": rows}
    print(f"median wall {summary['plain_wall_s']:.1f} s plain, {summary['rerun_wall_s']:.1f} s with --rerun; "
          f"inside the recorder {summary['recorder_s']:.2f} s = {100 * summary['recorder_share_of_wall']:.1f} % of the wall time")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
