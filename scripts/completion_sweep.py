"""How good must completed depth be for a grasp to succeed? The degraded-oracle sweep.

The paper's protocol (experiments of 7-8 novel objects) on identical scene seeds for the oracle,
ground truth with a glass bias, with correlated glass noise and with phantom points off the glass
at a ladder of levels, and for raw, inpaint and DFNet depth placed at their measured glass RMSE
and phantom share. Writes docs/completion_sweep_table.md (findings and table), .json and .png
(success and completion against glass RMSE and against the phantom share, Wilson 95 % whiskers).
Resumable: run it again with the same flags and it continues from the points in --work-dir.

Examples::

    python scripts/completion_sweep.py --workers 2                       # the full sweep
    python scripts/completion_sweep.py --bias 0.02,0.04 --noise 0.04 --phantom 0.1 --references raw \\
        --min-attempts 5 --out-dir out/sweep --work-dir out/sweep/work    # a small one
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from transcg.cli import cli_errors, image_size
from envs.backends import SIM_IMAGE_SIZE

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]


def _floats(text: str) -> tuple:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    from envs.completion_sweep import SweepConfig
    from grasping.depth_sources import split_depth_list  # a plug-in's ,key=value arguments stay with it

    d = SweepConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bias", type=_floats, default=d.bias_m, help="glass bias levels, metres towards the camera "
                   "(default %(default)s)")
    p.add_argument("--noise", type=_floats, default=d.noise_sigma_m, help="glass noise sigmas, metres (default %(default)s)")
    p.add_argument("--noise-corr-px", type=float, default=d.noise_corr_px, help="noise correlation length, pixels")
    p.add_argument("--phantom", type=_floats, default=d.phantom_fraction, help="phantom fractions of the off-glass "
                   "pixels (default %(default)s)")
    p.add_argument("--references", type=split_depth_list, default=d.references, help="depth sources placed on the axes "
                   "(default raw,inpaint,dfnet; '' for none)")
    p.add_argument("--min-attempts", type=int, default=d.min_attempts, help="attempts per point at least (default 30)")
    p.add_argument("--min-experiments", type=int, default=d.min_experiments, help="experiments per point at least")
    p.add_argument("--max-experiments", type=int, default=d.max_experiments, help="experiments per point at most")
    p.add_argument("--num-objects", default="7-8", help="objects per experiment: K or LO-HI (default 7-8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scene stream (same seed, same scenes)")
    p.add_argument("--engine", default="mujoco", choices=("mujoco", "pybullet"))
    p.add_argument("--quality", default="preview", choices=("preview", "default"), help="RGB render quality "
                   "(only DFNet reads the RGB)")
    p.add_argument("--camera", default="d435", choices=("d435", "l515"), help="the references' sensor model")
    p.add_argument("--image-size", type=image_size, default=SIM_IMAGE_SIZE)
    p.add_argument("--dfnet-weights", help="DFNet .safetensors (default transcg/weights/dfnet.safetensors)")
    p.add_argument("--planner", default="", metavar="NAME=VALUE,...", help="grasp-selection options of every point "
                   "(grasping.pipeline.PipelineConfig), e.g. ray_approach_max_deg=30; default: Table V's planner")
    p.add_argument("--guarded-retry", type=float, default=None, metavar="M", help="after a close on nothing, "
                   "retry up to M metres deeper, stopping at the gripper's first contact; default: one close")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="points run in this many processes")
    p.add_argument("--work-dir", default=str(ROOT / "runs" / "completion_sweep"),
                   help="where each point's experiments are kept (a rerun resumes from them)")
    p.add_argument("--first", default="", help="comma list of point specs to run before the others (e.g. "
                   "degraded:bias=0.02,degraded:bias=0.04); the default order is the oracle, the ladders from the "
                   "smallest error up, then the references")
    p.add_argument("--report-only", action="store_true", help="run nothing: write the outputs from the points "
                   "--work-dir holds so far (a stopped sweep's partial figures, marked as such)")
    p.add_argument("--out-dir", default=str(ROOT / "docs"), help="where the table, JSON and plot go (default docs/)")
    return p


@cli_errors
def main(argv=None) -> dict:
    """Run (or resume) the sweep and write its outputs; returns the findings."""
    from envs.completion_sweep import SweepConfig, load_sweep, run_sweep
    from envs.run_trials import parse_count
    from envs.sweep_report import findings, findings_text, markdown_table, write_sweep_outputs
    from grasping.pipeline import parse_planner_options

    args = build_parser().parse_args(argv)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    config = SweepConfig(bias_m=args.bias, noise_sigma_m=args.noise, noise_corr_px=args.noise_corr_px,
                         phantom_fraction=args.phantom, references=args.references, min_attempts=args.min_attempts,
                         min_experiments=args.min_experiments, max_experiments=args.max_experiments,
                         num_objects=parse_count(args.num_objects), seed=args.seed, engine=args.engine,
                         quality=args.quality, camera=args.camera, image_size=tuple(args.image_size),
                         dfnet_weights=args.dfnet_weights, planner=parse_planner_options(args.planner),
                         guarded_retry_m=args.guarded_retry)
    start = time.perf_counter()
    if args.report_only:
        results = load_sweep(config, args.work_dir)
        if not results:
            raise ValueError(f"--report-only: {args.work_dir} holds no point of this sweep yet")
        wall = sum(r.wall_s for r in results) / max(1, args.workers)  # the points' own time, shared by the workers
    else:
        from grasping.depth_sources import split_depth_list

        first = split_depth_list(args.first)
        results = run_sweep(config, args.work_dir, workers=args.workers, first=first)
        wall = time.perf_counter() - start
    command = "python scripts/completion_sweep.py " + " ".join(argv if argv is not None else sys.argv[1:])
    paths = write_sweep_outputs(results, args.out_dir, _config_dict(config), command.strip(), wall)
    f = findings(results)
    print(f"{markdown_table(results)}\n\n{findings_text(f)}\n\nwrote {', '.join(map(str, paths.values()))} "
          f"in {wall / 60:.1f} min")
    print(json.dumps({"wall_time_s": round(wall, 1), "findings": f}))
    return f


def _config_dict(config) -> dict:
    import dataclasses

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()}


if __name__ == "__main__":
    main()
