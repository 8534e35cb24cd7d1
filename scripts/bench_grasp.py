"""Benchmark grasp detection on a 20,000-point cloud: median seconds per stage.

  python scripts/bench_grasp.py [--weights runs/grasp_cpu/model.safetensors] [--net full|cpu|tiny]
                                [--precision fp32 bf16] [--repeats 5] [--threads 2] [--baseline] [--omp-spin]

Stages: sampling (to the network's input size), network, decoding, collision (model-free, 1 cm
voxels), NMS. The cloud is a synthetic table scene (ray-cast ground-truth depth, 640×360). Without
``--weights`` a randomly initialised network of the ``--net`` preset (default: full-size
GraspNet-baseline) is timed with every seed decoded (the worst case for collision and NMS).
Every precision given is timed in the same run (so their ratio is from one run). Prints a table per
precision, then one JSON line (top-level figures: the first precision; all under ``by_precision``).

OpenMP: unless the environment sets ``OMP_WAIT_POLICY`` (or ``--omp-spin`` is given), this script
sets it to PASSIVE before torch loads. With libgomp's default spin-waiting every parallel op can
cost a scheduler slice (~8 ms) when the other core is busy, which on this shared 2-core machine
dominates the time at ``--threads 2``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from transcg.cli import cli_errors


STAGES = ("sampling", "network", "decoding", "collision", "nms")


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", default=None)
    p.add_argument("--net", default="full", choices=("full", "cpu", "tiny"), help="preset without --weights")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--points", type=int, default=20000)
    p.add_argument("--precision", nargs="+", default=None, choices=("fp32", "bf16", "auto"),
                   help="default: fp32, and bf16 where this CPU has it natively (see transcg.cpu)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--baseline", action="store_true", help="also time the analytic antipodal planner")
    p.add_argument("--omp-spin", action="store_true", help="keep libgomp's default spin-waiting")
    args = p.parse_args(argv)
    if "torch" not in sys.modules and not args.omp_spin:  # libgomp reads it once, when torch loads
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    import torch

    from grasping.pointcloud import CloudConfig, depth_to_cloud
    from grasping.synthetic import default_camera, demo_scene, render_depth
    from transcg.cpu import cpu_features, omp_wait_policy, resolve_precision

    if args.precision is None:
        args.precision = ["fp32"] + (["bf16"] if cpu_features().bf16_native else [])
    torch.set_num_threads(args.threads)
    K, T = default_camera((640, 360))
    depth, _ = render_depth(demo_scene(), K, T, (640, 360))
    cloud = depth_to_cloud(depth, K, CloudConfig(num_points=args.points), seed=0)
    by_precision = {}
    for precision in args.precision:
        det = _detector(args, precision)
        by_precision[precision] = _time_detector(det, cloud, args.repeats)
        _print_table(by_precision[precision], len(cloud), args, precision, det)
    first = by_precision[args.precision[0]]
    result = {"detect_s_median": first["total"], "detect_cpu_s_median": first["cpu_total"],
              **{f"{s}_s": first["wall"][s] for s in STAGES},
              "num_points": len(cloud), "threads": args.threads, "precision": args.precision[0],
              "device": args.device, "trained": bool(args.weights), "net": "weights" if args.weights else args.net,
              "repeats": args.repeats, "omp_wait_policy": omp_wait_policy(),
              "by_precision": {k: {"detect_s_median": v["total"], "network_s": v["wall"]["network"]}
                               for k, v in by_precision.items()},
              **cpu_features().to_dict(), "detector_path": resolve_precision("auto", args.device)}
    if args.baseline:
        result["baseline_s_median"] = _time_baseline(cloud, args.repeats)
        print(f"{'baseline':<12}{result['baseline_s_median']:>10.4f}")
    print(json.dumps(result))


def _detector(args, precision: str):
    import torch

    from grasping.detector import DetectorConfig, GraspDetector, GraspNetBaseline

    if args.weights:
        return GraspDetector.load(args.weights, device=args.device, precision=precision)
    cfg = {"full": DetectorConfig(), "cpu": DetectorConfig.cpu(), "tiny": DetectorConfig.tiny()}[args.net]
    torch.manual_seed(0)
    return GraspDetector(GraspNetBaseline(cfg), device=args.device, precision=precision, objectness_only=False)


def _time_detector(det, cloud: np.ndarray, repeats: int) -> dict:
    """Median wall and process-CPU seconds per stage over ``repeats`` runs (after one warm-up)."""
    det.detect(cloud, seed=0)
    runs, cpus, counts = [], [], []
    for r in range(repeats):
        t, c = {}, {}
        counts.append(len(det.detect(cloud, seed=r, timings=t, cpu_timings=c)))
        runs.append(t)
        cpus.append(c)
    return {"wall": {s: round(float(np.median([t[s] for t in runs])), 4) for s in STAGES},
            "cpu": {s: round(float(np.median([c[s] for c in cpus])), 4) for s in STAGES},
            "total": round(float(np.median([sum(t.values()) for t in runs])), 4),
            "cpu_total": round(float(np.median([sum(c.values()) for c in cpus])), 4),
            "grasps": int(np.median(counts))}


def _print_table(res: dict, num_points: int, args, precision: str, det) -> None:
    from transcg.cpu import omp_wait_policy

    net = "weights " + args.weights if args.weights else f"random {args.net} net"
    print(f"grasp detection, {num_points} points, {args.threads} threads, {precision}, {net}, device {det.device}, "
          f"OMP_WAIT_POLICY={omp_wait_policy()}")
    print(f"{'stage':<12}{'wall s':>10}{'cpu s':>10}")
    for s in STAGES:
        print(f"{s:<12}{res['wall'][s]:>10.4f}{res['cpu'][s]:>10.4f}")
    print(f"{'total':<12}{res['total']:>10.4f}{res['cpu_total']:>10.4f}   ({res['grasps']} grasps; cpu = process "
          f"CPU time, the wall time on an idle machine when threads = 1)")


def _time_baseline(cloud: np.ndarray, repeats: int) -> float:
    from grasping.baseline import AntipodalPlanner

    planner = AntipodalPlanner()
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        planner.plan(cloud, seed=r)
        times.append(time.perf_counter() - t0)
    return round(float(np.median(times)), 4)


if __name__ == "__main__":
    main()
