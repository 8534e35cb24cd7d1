"""Grasping trials with the paper's protocol (TransCG Table V) in simulation or on the real robot.

E experiments of K objects placed at random (test objects by default); grasp until every object is
grasped or one object has failed 3 times. Prints Table V (objects, attempts, success rate =
successful attempts / attempts, completion rate = grasped / objects) per experiment and in total, for each
depth source; ``--json`` / ``--csv`` keep every attempt with its outcome kind.

Examples::

    python scripts/grasp_trials.py                                  # 5 experiments, 7-8 test objects
    python scripts/grasp_trials.py --experiments 1 --num-objects 3 --depth raw,inpaint,gt --json out.json
    python scripts/grasp_trials.py --backend real --real-config real.json           # dry run
    python scripts/grasp_trials.py --backend real --real-config real.json --execute # moves the arm
    python scripts/grasp_trials.py --paper            # Table V in simulation -> docs/table_v_sim.*
    python scripts/grasp_trials.py --validation --depth dfnet --dfnet-weights W.safetensors --json val.json

``--paper`` runs the paper's protocol (5 experiments of 7-8 novel objects, D435-like camera at the
default render quality) for raw, inpaint, dfnet, dfnet_paper and gt depth on identical scenes on --engine, the
gt (oracle) row on pybullet too, and writes docs/table_v_sim.md (markdown table), .png (bar chart
with 95 % intervals) and .json. DFNet is skipped, with the reason, until its weights exist.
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

DEPTH_HELP = ("what the detector sees: raw (sensor), dfnet (completed by the shipped network, "
              "transcg/weights/dfnet.safetensors, or --dfnet-weights), dfnet_paper (completed by the exact DFNet "
              "of the paper, transcg/weights/dfnet_paper.safetensors), gt (simulated ground truth, an oracle), "
              "inpaint (OpenCV inpainting of the missing pixels, a classical baseline), degraded:key=value,... "
              "(gt with controlled errors, e.g. degraded:bias=0.02,noise=0.01; docs/completion_sweep.md). A "
              "comma list (e.g. raw,inpaint,gt) runs each on identical scenes. Your own network: MODULE:FACTORY[,key=value] "
              "(a dotted module or a .py file and a factory returning a transcg.completion.DepthCompletion, e.g. "
              "docs/examples/my_completion.py:make_completion; docs/trials.md#your-own-depth-completion). Default inpaint")
DETECTOR_HELP = ("analytic (antipodal sampling on the cloud, grasping/baseline.py; needs no training) or "
                 "learned (GraspNet-baseline network; shipped weights grasping/weights/detector.safetensors, "
                 "see detector.json there). Default analytic: it scores higher than the shipped network "
                 "(AP 21.2 vs 13.4 on ground-truth depth)")


def floats(text: str) -> tuple:
    """``"0.1,0.2,0.3"`` -> (0.1, 0.2, 0.3) (an argparse type)."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiments", type=int, default=5, help="number of experiments E (default 5, as the paper)")
    p.add_argument("--num-objects", default="7-8", help="objects per experiment: K or LO-HI drawn at random (default 7-8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the experiment scenes (same seed, same scenes)")
    p.add_argument("--depth", default="inpaint", help=DEPTH_HELP)
    p.add_argument("--detector", default="analytic", choices=("analytic", "learned"), help=DETECTOR_HELP)
    p.add_argument("--backend", default="sim", choices=("sim", "real"))
    p.add_argument("--engine", default="mujoco", choices=("mujoco", "pybullet"), help="physics engine")
    p.add_argument("--camera", default="d435", choices=("d435", "l515", "ideal"),
                   help="sensor model: D435-like active stereo, L515-like ToF, or ideal (exact depth)")
    p.add_argument("--quality", default="preview", choices=("preview", "default"), help="render quality")
    p.add_argument("--image-size", type=image_size, default=SIM_IMAGE_SIZE,
                   help="simulated camera image WxH (default %dx%d)" % SIM_IMAGE_SIZE)
    p.add_argument("--split", default="test", choices=("train", "test"), help="object set (default test)")
    p.add_argument("--objects-dir", help="folder of your own meshes (OBJ/STL/PLY) to use as the objects, with "
                   "optional objects.yaml / <mesh>.yaml options (docs/objects.md#your-own-meshes)")
    p.add_argument("--mesh-scale", type=float, help="metres per file unit of the --objects-dir meshes (e.g. 0.001 "
                   "for millimetres; default: decided from each mesh's size, with a warning saying what was assumed)")
    p.add_argument("--real-config", help="envs.real config file (JSON/YAML) for --backend real")
    p.add_argument("--execute", action="store_true", help="real backend: really move the arm (default: dry run)")
    p.add_argument("--drop-xyz", type=floats, help="X,Y,Z world position (m) where grasped objects are released, "
                   "outside the objects' area (default: sim -0.15,0.40,0.30; real: the config's cell.drop_xyz_m)")
    p.add_argument("--home-joints", type=floats, help="real backend: 6 home joint angles in rad (default: the "
                   "config's cell.home_joints_rad, else the angles at connection); checked against the workspace")
    p.add_argument("--tracker-pose", type=floats, help="real backend: T_world_tracker as 16 numbers, row-major "
                   "(default: the config's cell.T_world_tracker; without one, objects are only counted)")
    p.add_argument("--dfnet-weights", help="DFNet .safetensors (default transcg/weights/dfnet.safetensors)")
    p.add_argument("--planner", default="", metavar="NAME=VALUE,...",
                   help="grasp-selection options (grasping.pipeline.PipelineConfig), e.g. ray_approach_max_deg=30 "
                        "(docs/trials.md#planner-options); default: Table V's planner")
    p.add_argument("--guarded-retry", type=float, default=None, metavar="M",
                   help="sim: after a close on nothing, open and approach up to M metres deeper, stopping at the "
                        "gripper's first contact, and close again (docs/trials.md#planner-options); default: one close")
    p.add_argument("--guarded-approach", type=float, default=None, metavar="N",
                   help="sim: approach as a guarded move that stops where the gripper first feels N newtons, "
                        "backs off and closes there (docs/trials.md#planner-options); default: Table V's approach")
    p.add_argument("--guarded-recenter", type=float, default=None, metavar="M",
                   help="sim, with --guarded-approach: when the approach stops on one finger only (the pad landed on "
                        "the object), back up, move over M metres towards that finger along the closing axis, so that it "
                        "passes beyond the object's edge, and "
                        "approach again, once (docs/trials.md#planner-options); default: close where it stopped")
    p.add_argument("--render-every-capture", action="store_true",
                   help="sim: render every capture anew, even after an attempt that moved nothing (default: such a "
                   "capture keeps the last renders and draws new sensor noise; docs/sensors.md)")
    p.add_argument("--network-rgb", action=argparse.BooleanOptionalAction, default=None,
                   help="sim: path-trace the RGB only at the pixels DFNet reads (its nearest resize to 320x240: a "
                   "third of the RGB's time at 640x360), for dfnet and dfnet_paper rows "
                   "(docs/trials.md#where-an-attempts-time-goes); --no-network-rgb: every pixel; default: the "
                   "grid wherever it applies (sim, no --strip or --rerun, DFNet sources only)")
    p.add_argument("--device", help="torch device of DFNet, the learned detector and plug-ins: cpu, cuda, cuda:1 "
                   "(default: CUDA when available, else CPU)")
    p.add_argument("--on-plugin-error", default="continue", choices=("continue", "stop"),
                   help="when a --depth plug-in raises or returns a bad depth during a run: record a plugin_error "
                   "attempt and go on (default), or stop that plug-in's run (its finished experiments are kept)")
    p.add_argument("--detector-weights", help="detector .safetensors (default grasping/weights/detector.safetensors)")
    p.add_argument("--json", help="write every experiment and attempt, and the totals, to this JSON file")
    p.add_argument("--csv", help="write one row per attempt to this CSV file")
    p.add_argument("--strip", help="write an image strip (RGB + grasp | raw depth | planner depth) per attempt here")
    p.add_argument("--rerun", metavar="FILE.rrd", help="write every attempt to one Rerun recording (3D: the depths "
                   "as point clouds, grasps, the arm's motion; docs/visual_logs.md); needs pip install -e '.[viz]'")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--paper", action="store_true", help="Table V in simulation: the paper's protocol for "
                   "raw, inpaint, dfnet, dfnet_paper and gt on identical scenes (and gt on pybullet); writes --out-dir")
    p.add_argument("--per-object", action="store_true", help="each of the 12 test objects alone, grasped "
                   "from ground-truth depth in 3 scenes, on mujoco and pybullet; writes --out-dir/oracle_per_object.md")
    p.add_argument("--validation", action="store_true", help="the DFNet promotion rule's validation trials "
                   "(envs/validation_trials.py): training-split objects, 2 experiments of 6 at each of the 20 seeds "
                   "4242, 4343, ..., 6161, preview quality; --depth and the planner and execution options as given, "
                   "--experiments, --num-objects, --split, --quality and --seed ignored; prints the pooled totals")
    p.add_argument("--workers", type=int, default=None,
                   help="processes that run the experiments (one per depth source and seed; --per-object: "
                   "one per engine); the results do not depend on it (default: 2, or 1 on a 1-core machine; "
                   "1 with --backend real or --rerun, which take one process)")
    p.add_argument("--out-dir", default=str(Path(__file__).resolve().parents[1] / "docs"),
                   help="where --paper writes table_v_sim.md/.png/.json (default docs/)")
    return p


def options_from_args(args):
    from envs.run_trials import TrialsOptions, parse_count
    from grasping.pipeline import parse_planner_options
    from grasping.depth_sources import split_depth_list

    return TrialsOptions(
        experiments=args.experiments, num_objects=parse_count(args.num_objects), seed=args.seed,
        depths=split_depth_list(args.depth), detector=args.detector,
        backend=args.backend, engine=args.engine, camera=args.camera, quality=args.quality,
        image_size=args.image_size, split=args.split, objects_dir=args.objects_dir, mesh_scale=args.mesh_scale,
        real_config=args.real_config,
        execute=args.execute, dfnet_weights=args.dfnet_weights, detector_weights=args.detector_weights,
        strip_dir=args.strip, rerun=args.rerun,
        on_plugin_error=args.on_plugin_error, device=args.device, drop_xyz=args.drop_xyz, home_joints=args.home_joints,
        tracker_pose=args.tracker_pose, planner=parse_planner_options(args.planner),
        guarded_retry_m=args.guarded_retry, guarded_approach_n=args.guarded_approach,
        guarded_recenter_m=args.guarded_recenter,
        render_every_capture=args.render_every_capture, network_rgb=args.network_rgb)


@cli_errors
def main(argv=None) -> dict:
    """Run the trials; returns the JSON-ready results (also printed as Table V)."""
    from grasping.pipeline import MissingWeightsError
    from envs.run_trials import run_trials
    from envs.validation_trials import VALIDATION_PROTOCOL, VALIDATION_SEEDS, run_validation
    from grasping.trials import format_table_v, results_dict, write_csv, write_json

    args = build_parser().parse_args(argv)
    if args.workers is None:
        args.workers = 1 if (args.backend == "real" or args.rerun) else min(2, os.cpu_count() or 1)
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.paper:
        return paper_main(args, sys.argv[1:] if argv is None else list(argv))
    if args.per_object:
        return per_object_main(args)
    if args.validation and (args.backend != "sim" or args.rerun):
        raise SystemExit("error: --validation runs in simulation, without --rerun")
    try:
        opts = options_from_args(args)
        start = time.perf_counter()
        prompt = input if (args.backend == "real" and sys.stdin.isatty()) else None
        runs = (run_validation(opts, workers=args.workers, progress=not args.no_progress) if args.validation
                else run_trials(opts, progress=not args.no_progress, prompt=prompt, workers=args.workers))
    except (MissingWeightsError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None
    config = {**opts.to_dict(), "wall_time_s": round(time.perf_counter() - start, 1)}
    if args.validation:
        config.update(VALIDATION_PROTOCOL, seed=None, validation_seeds=list(VALIDATION_SEEDS))
    for label, exps in runs.items():
        print(format_table_v(exps, title=f"\nTable V ({label}, {opts.backend}/{opts.engine}/{opts.camera})"))
    if args.json:
        write_json(args.json, runs, config)
    if args.csv:
        write_csv(args.csv, runs)
    results = results_dict(runs, config)
    summary = {label: r["total"] for label, r in results["runs"].items()}
    print(json.dumps({"wall_time_s": config["wall_time_s"], "totals": summary}))
    return results


def per_object_main(args) -> dict:
    """``--per-object``: the oracle on each test object alone, both engines; writes the table."""
    from envs.paper_table import per_object_markdown, per_object_oracle
    from envs.processes import in_processes
    from transcg.io import atomic_write_text

    start = time.perf_counter()
    engines = ("mujoco", "pybullet")
    show = not args.no_progress and args.workers <= 1
    results = dict(zip(engines, in_processes(per_object_oracle, [(e, 3, 1000, None, show) for e in engines],
                                             args.workers)))
    wall = round(time.perf_counter() - start, 1)
    table = per_object_markdown(results)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "oracle_per_object.md", f"{table}\n\nMade by `python scripts/grasp_trials.py "
                                                    f"--per-object` in {wall / 60:.1f} min.\n")
    print(f"{table}\n\nwrote {out}/oracle_per_object.md in {wall / 60:.1f} min")
    return results


def paper_main(args, argv: list[str]) -> dict:
    """``--paper``: every depth source with the paper's protocol; writes the table and chart
    (``argv``: the command line, quoted in the table)."""
    from envs.paper_table import PAPER_DEPTHS, markdown_table, paper_options, run_paper, write_paper_outputs
    from grasping.pipeline import parse_planner_options
    from grasping.trials import format_table_v

    if args.backend != "sim":
        raise SystemExit("error: --paper runs in simulation (--backend sim)")
    plugins = paper_plugins(args)
    opts = paper_options(seed=args.seed, engine=args.engine, image_size=args.image_size,
                         dfnet_weights=args.dfnet_weights, detector=args.detector,
                         detector_weights=args.detector_weights, device=args.device,
                         on_plugin_error=args.on_plugin_error, planner=parse_planner_options(args.planner),
                         guarded_retry_m=args.guarded_retry, guarded_approach_n=args.guarded_approach,
                         guarded_recenter_m=args.guarded_recenter,
                         render_every_capture=args.render_every_capture, network_rgb=args.network_rgb)
    start = time.perf_counter()
    rows = run_paper(opts, depths=PAPER_DEPTHS + plugins, progress=not args.no_progress, workers=args.workers)
    wall = round(time.perf_counter() - start, 1)
    for r in rows:
        if r.skipped:
            print(f"\n{r.depth}/{r.engine}: skipped: {r.skipped}")
        else:
            print(format_table_v(r.experiments, title=f"\nTable V ({r.depth}, sim/{r.engine}/{r.camera}, "
                                                       f"{r.wall_s / 60:.1f} min)"))
    command = table_command(argv)
    paths = write_paper_outputs(rows, args.out_dir, {**opts.to_dict(), "wall_time_s": wall}, command)
    print(f"\n{markdown_table(rows)}\n\nwrote {', '.join(map(str, paths.values()))} in {wall / 60:.1f} min")
    summary = {f"{r.depth}/{r.engine}": (r.totals or {"skipped": r.skipped}) for r in rows}
    print(json.dumps({"wall_time_s": wall, "totals": summary}))
    return {"rows": rows, "wall_time_s": wall}


#: Options that do not change what the table measures, left out of the command it quotes (with
#: the number of values each takes).
OPERATIONAL_OPTIONS = {"--workers": 1, "--no-progress": 0, "--out-dir": 1}


def table_command(argv: list[str]) -> str:
    """The command line a table quotes: ``argv`` (this script's arguments) less
    :data:`OPERATIONAL_OPTIONS`, so that every option that shaped the rows is named."""
    import shlex

    kept, i = [], 0
    while i < len(argv):
        name = argv[i].split("=", 1)[0]
        if name in OPERATIONAL_OPTIONS:
            i += 1 + (OPERATIONAL_OPTIONS[name] if "=" not in argv[i] else 0)
            continue
        kept.append(argv[i])
        i += 1
    return " ".join(["python scripts/grasp_trials.py", *map(shlex.quote, kept)])


def paper_plugins(args) -> tuple:
    """``--paper``: the plug-in specs of ``--depth`` (rows added to Table V after the paper's four),
    each loaded and checked now, so that a bad one fails before any row runs."""
    from grasping.degraded import is_degraded_spec
    from grasping.depth_sources import split_depth_list
    from transcg.plugins import is_plugin_spec, load_plugin

    plugins = tuple(d for d in split_depth_list(args.depth) if is_plugin_spec(d) and not is_degraded_spec(d))
    for spec in plugins:
        load_plugin(spec, device=args.device)
    return plugins


if __name__ == "__main__":
    main()
