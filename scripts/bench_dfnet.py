#!/usr/bin/env python
"""Benchmark DFNet inference on this machine at 320×240, batch 1.

    python scripts/bench_dfnet.py                     # fit a few steps on synthetic frames, then time
    python scripts/bench_dfnet.py --weights runs/dfnet/best.safetensors --threads 2 --compile
    python scripts/bench_dfnet.py --weights transcg/weights/dfnet_paper.safetensors --data-root data/sim-s48  # metrics on test frames
    python scripts/bench_dfnet.py --train [--data data/sim-small]   # training-step options instead
    python scripts/bench_dfnet.py --auto --threads 2   # what precision="auto" runs for random, shipped, unseen weights

For each configuration (fp32 eager; fp32 channels-last with BatchNorm folded; fp32 with NNPACK's
Winograd 3×3 convolutions; int8 through torch's oneDNN quantized engine = "auto" on CPUs without
native bf16 for weights with an int8 calibration (``transcg.int8``; other weights are calibrated
here on synthetic frames); bf16 autocast; bf16 channels-last folded = "auto" on AMX CPUs;
optionally torch.compile) it prints the median ms per frame (all configurations timed in
alternating rounds, so that their ratios come from the same stretch of a shared machine), the
metrics on the same frames (synthetic, or ``--frames`` test-split frames of ``--data-root`` spread
over the split) and their largest relative difference from fp32, and the achieved GFLOP/s against
this machine's own fp32/bf16 matmul GFLOP/s measured in the same run (int8 rows: against fp32's). "CPU ms" is the process CPU time per frame (on 1 thread: about the idle-machine wall time).
The last line is one JSON object; ``ms_per_frame`` is the fastest configuration whose metrics
match fp32 within 1 %, ``dfnet_path`` what ``precision="auto"`` runs here
(``transcg.fast_inference.resolve_dfnet_path``'s rule: int8 also for weights without a
calibration on a CPU without native bf16, which it calibrates on first use). bf16 configurations run only where this CPU has native bf16 (see
``transcg.cpu``); elsewhere they would be emulated, many times slower than fp32.

``--train`` instead times optimiser steps of each CPU training option (full 320×240 frames or
160×128 crops, fp32 or bf16 autocast, NCHW or NHWC), in two alternating rounds so that their
ratios come from the same stretch of a shared machine, and, with ``--data``, how fast the dataset delivers samples from
PNGs and from the decoded cache.

``--auto`` instead builds what ``precision="auto"`` runs (``transcg.fast_inference.resolve_dfnet_path``)
for three sets of weights in one run: random (a fresh DFNet), the shipped ones (which carry an int8
calibration) and weights the project has never seen (the shipped ones with 1 % noise on every
tensor, saved to a temporary folder without a calibration: ``auto`` calibrates them on the packaged
held-out sample, checks the six metrics against fp32 and caches the scales beside them, or falls
back to fp32). For each it prints the path, the set-up seconds (calibration included), the median
ms of fp32 eager and of the chosen path timed in alternating rounds, their ratio and the largest
relative metric difference from fp32 on the held-out sample.
"""

import argparse
import functools
import json
import os
import statistics
import tempfile
from pathlib import Path

import torch

from transcg.benchmark import (count_flops, interleaved_timings_ms, loading_rates, matmul_gflops,
                               max_relative_metric_diff, metrics_of, quick_fit, synthetic_batch, train_options,
                               train_step_rates)
from transcg.cpu import cpu_features, omp_wait_policy, resolve_conv_path, resolve_precision
from transcg.evaluate import model_size_mb, peak_rss_mb
from transcg.fast_inference import auto_calibrates, build_inference_model, resolve_dfnet_path
from transcg.gated_dfnet import GatedHeightDFNet
from transcg.int8 import calibrate, find_calibration, synthetic_frames
from transcg.model import DFNet, count_parameters
from transcg.weights_io import load_dfnet
from transcg.cli import cli_errors


#: The configuration that ``precision="auto"`` builds, by :func:`transcg.cpu.resolve_conv_path`'s path.
AUTO_CONFIG = {"bf16": "bf16 cl+fold", "int8": "int8", "winograd": "fp32 winograd", "fp32": "fp32 cl+fold"}


def configurations(model: DFNet, compile: bool, int8_calibration=None) -> dict:
    """name -> (predict(rgb, depth), dtype whose matmul roofline applies; fp32's for int8). A
    GatedHeightDFNet (the shipped network) has fp32 and int8 paths only (Winograd and bf16 are DFNet's)."""
    variant = isinstance(model, GatedHeightDFNet)
    def autocast(rgb, depth):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return model(rgb, depth).float()

    configs = {
        "fp32 eager": (model, torch.float32),
        "fp32 cl+fold": (build_inference_model(model, "fp32"), torch.float32),
    }
    if cpu_features().nnpack and not variant:
        configs["fp32 winograd"] = (build_inference_model(model, "winograd"), torch.float32)
    if cpu_features().int8:
        configs["int8"] = (build_inference_model(model, "int8", int8_calibration=int8_calibration), torch.float32)
    if cpu_features().bf16_native and not variant:
        configs["bf16 autocast"] = (autocast, torch.bfloat16)
        configs["bf16 cl+fold"] = (build_inference_model(model, "bf16"), torch.bfloat16)
    if compile and cpu_features().bf16_native and not variant:
        configs["bf16 compiled"] = (build_inference_model(model, "bf16", compile=True), torch.bfloat16)
    return configs


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", type=Path, help="trained weights; default: fit a fresh DFNet for --fit-steps")
    p.add_argument("--fit-steps", type=int, default=80)
    p.add_argument("--frames", type=int, default=None,
                   help="320×240 frames for the metrics (default 12 test frames with --data-root, on 6 int8's "
                        "δ moved 1.0 %% by noise; 6 synthetic frames without)")
    p.add_argument("--data-root", type=Path, help="metrics on --frames test-split frames of this dataset, not synthetic")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--compile", action="store_true", help="also time torch.compile (about a minute to build)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train", action="store_true", help="time the training-step options instead")
    p.add_argument("--data", type=Path, help="with --train: a TransCG-layout dataset to time loading on")
    p.add_argument("--auto", action="store_true", help="time what precision='auto' runs for random, shipped and "
                   "uncalibrated weights instead")
    args = p.parse_args(argv)
    if args.repeats < 1 or args.threads < 1:
        raise ValueError(f"--repeats and --threads must be >= 1, got {args.repeats} and {args.threads}")
    if args.train:
        return bench_training(args)
    if args.auto:
        return bench_auto(args)
    torch.manual_seed(args.seed)
    if args.weights:
        model = load_dfnet(args.weights)
    else:
        model = DFNet()
        torch.set_num_threads(1)  # the same fitted model whatever --threads is
        losses = quick_fit(model, steps=args.fit_steps, seed=args.seed)
        print(f"fitted {args.fit_steps} steps on synthetic 96×72 frames: loss {losses[0]:.4f} -> {losses[-1]:.4f}")
    torch.set_num_threads(args.threads)
    model.eval()
    # int8 scales: the weights' own (real frames), else measured here on synthetic frames (not the metric frames)
    calibration = find_calibration(model, args.weights)
    int8_source = "weights" if calibration is not None else "synthetic frames"
    if calibration is None and cpu_features().int8:
        calibration = calibrate(model, synthetic_frames(4, seed=args.seed + 20_000))
    frames = args.frames or (12 if args.data_root else 6)
    batch = (test_frames(args.data_root, frames) if args.data_root
             else synthetic_batch(frames, 320, 240, seed=args.seed + 10_000))
    rgb1, depth1 = batch["rgb"][:1], batch["depth"][:1]
    gflop = count_flops(model, rgb1, depth1) / 1e9
    roof = {torch.float32: matmul_gflops(torch.float32)}
    roof[torch.bfloat16] = matmul_gflops(torch.bfloat16) if cpu_features().bf16_native else None
    configs = configurations(model, args.compile, calibration)
    results = {name: metrics_of(predict, batch) for name, (predict, _) in configs.items()}  # also warms up
    reference, ref_pred = results["fp32 eager"]
    with torch.inference_mode():
        timed = interleaved_timings_ms({name: functools.partial(predict, rgb1, depth1)
                                        for name, (predict, _) in configs.items()}, warmup=1, rounds=args.repeats)
    rows = {}
    for name, (_, dtype) in configs.items():
        metrics, pred = results[name]
        times = timed[name]["wall"]
        ms = statistics.median(times)
        rows[name] = {"ms": ms, "min_ms": min(times), "cpu_ms": statistics.median(timed[name]["cpu"]), "metrics": metrics,
                      "rel_diff": max_relative_metric_diff(metrics, reference),
                      "max_abs_diff_mm": float((pred - ref_pred).abs().max()) * 1000,
                      "p99_abs_diff_mm": float((pred - ref_pred).abs().flatten().quantile(0.99)) * 1000,
                      "gflops_s": gflop / (ms / 1000), "roofline": roof[dtype],
                      "dtype": "int8" if name == "int8" else str(dtype).split(".")[-1]}
    print_table(rows, gflop, roof, args.threads)
    matching = {k: r for k, r in rows.items() if r["rel_diff"] <= 0.01}
    best = min(matching, key=lambda k: matching[k]["ms"])
    print(json.dumps({
        "ms_per_frame": round(rows[best]["ms"], 2), "config": best,
        "ms_per_frame_fp32_eager": round(rows["fp32 eager"]["ms"], 2),
        "ratio_to_fp32_eager": {k: round(r["ms"] / rows["fp32 eager"]["ms"], 3) for k, r in rows.items()},
        "configs_ms": {k: round(r["ms"], 2) for k, r in rows.items()},
        "configs_min_ms": {k: round(r["min_ms"], 2) for k, r in rows.items()},
        "configs_cpu_ms": {k: round(r["cpu_ms"], 2) for k, r in rows.items()},
        "max_rel_metric_diff": {k: round(r["rel_diff"], 5) for k, r in rows.items()},
        "gflops_per_frame": round(gflop, 3), "matmul_gflops_fp32": round(roof[torch.float32], 1),
        "matmul_gflops_bf16": roof[torch.bfloat16] and round(roof[torch.bfloat16], 1),
        "achieved_ratio": round(rows[best]["gflops_s"] / rows[best]["roofline"], 3),
        "params": count_parameters(model), "size_mb": round(model_size_mb(model), 3),
        "peak_mb": round(peak_rss_mb(), 1), "threads": args.threads, **cpu_features().to_dict(),
        # weights without a calibration are calibrated on first use where that is the fast path
        # (unless the check fails, which --auto measures)
        "dfnet_path": (AUTO_CONFIG[resolve_dfnet_path(model, "auto", weights_path=args.weights)[0]]
                       if isinstance(model, GatedHeightDFNet) else
                       AUTO_CONFIG[resolve_conv_path("auto",
                                                     int8_calibrated=int8_source == "weights" or auto_calibrates())]),
        "int8_scales_from": int8_source, "metric_frames": str(args.data_root or "synthetic"),
        "omp_wait_policy": omp_wait_policy(), "load_avg_1min": round(os.getloadavg()[0], 2),
    }))


def auto_weights(folder: Path, seed: int) -> dict:
    """name -> weights file: random, the packaged DFNet's, and those perturbed (never seen)."""
    from transcg.infer import paper_weights_path
    from transcg.weights_io import save_weights

    torch.manual_seed(seed)
    save_weights(DFNet().eval(), folder / "random.safetensors")
    shipped = load_dfnet(paper_weights_path())
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for tensor in shipped.state_dict().values():
            if tensor.is_floating_point() and tensor.numel() > 1:
                tensor += 0.01 * tensor.std() * torch.randn(tensor.shape, generator=g)
    save_weights(shipped, folder / "unseen.safetensors")
    return {"random": folder / "random.safetensors", "packaged DFNet (calibrated)": paper_weights_path(),
            "unseen (uncalibrated)": folder / "unseen.safetensors"}


def bench_auto(args) -> None:
    """``--auto``: path, set-up time, ms and metric difference of precision='auto' for three sets of weights."""
    import time
    import warnings

    from transcg.fast_inference import resolve_dfnet_path
    from transcg.int8 import heldout_batch, int8_check

    torch.set_num_threads(args.threads)
    batch = heldout_batch()
    rgb1, depth1 = batch["rgb"][:1], batch["depth"][:1]
    rows, fns = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for name, path in auto_weights(Path(folder), args.seed).items():
            model = load_dfnet(path).eval()
            start = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RuntimeWarning)
                chosen, calibration = resolve_dfnet_path(model, "auto", weights_path=path)
                net = build_inference_model(model, chosen, int8_calibration=calibration, weights_path=path)
            setup_s = time.perf_counter() - start
            with torch.inference_mode():
                check = int8_check(model, net, batch)
            auto = calibration.info.get("auto_check") if calibration is not None else None
            rows[name] = {"path": AUTO_CONFIG[chosen], "setup_s": setup_s,
                          "rel_diff": check["max_relative_metric_diff"],
                          "scales": ("check failed" if calibration is None and caught else "none" if calibration is None
                                     else "measured now" if auto else "the weights'"),
                          "warning": " ".join(str(w.message) for w in caught)[:200]}
            fns[f"{name}|fp32 eager"] = functools.partial(model, rgb1, depth1)
            fns[f"{name}|auto"] = functools.partial(net, rgb1, depth1)
        with torch.inference_mode():
            timed = interleaved_timings_ms(fns, warmup=1, rounds=args.repeats)
    for name, row in rows.items():
        row["eager_ms"] = statistics.median(timed[f"{name}|fp32 eager"]["wall"])
        row["auto_ms"] = statistics.median(timed[f"{name}|auto"]["wall"])
        row["ratio"] = row["auto_ms"] / row["eager_ms"]
    print(f"precision='auto' for three sets of weights, {args.threads} threads, CPU {cpu_features().capability}, "
          f"bf16 native: {cpu_features().bf16_native}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"metrics on the {len(batch['rgb'])} held-out frames")
    print(f"{'weights':<22} {'auto path':<14} {'scales':<13} {'setup s':>7} {'eager ms':>8} {'auto ms':>8} "
          f"{'× eager':>7} {'rel.diff':>8}")
    for name, r in rows.items():
        print(f"{name:<22} {r['path']:<14} {r['scales']:<13} {r['setup_s']:7.1f} {r['eager_ms']:8.1f} {r['auto_ms']:8.1f} "
              f"{r['ratio']:7.2f} {r['rel_diff']:8.4f}")
        if r["warning"]:
            print(f"  {name}: {r['warning']}")
    print(json.dumps({"auto": {k: {"path": r["path"], "scales": r["scales"], "setup_s": round(r["setup_s"], 1),
                                   "ms_fp32_eager": round(r["eager_ms"], 2), "ms_auto": round(r["auto_ms"], 2),
                                   "ratio_to_fp32_eager": round(r["ratio"], 3), "max_rel_metric_diff": round(r["rel_diff"], 5)}
                               for k, r in rows.items()},
                      "threads": args.threads, **cpu_features().to_dict(), "omp_wait_policy": omp_wait_policy(),
                      "load_avg_1min": round(os.getloadavg()[0], 2)}))


def test_frames(root: Path, count: int) -> dict:
    """``count`` test-split samples spread over the split, as a batch dict like :func:`synthetic_batch`'s
    (``mask``: transparent ∩ valid ground truth, the pixels the metrics use)."""
    from transcg.training_data import TransCGDataset

    dataset = TransCGDataset(root, "test", augment=False)
    picked = [round(i * (len(dataset) - 1) / max(count - 1, 1)) for i in range(min(count, len(dataset)))]
    samples = [dataset[i] for i in picked]
    return {"rgb": torch.stack([s["rgb"] for s in samples]), "depth": torch.stack([s["depth"] for s in samples]),
            "depth_gt": torch.stack([s["depth_gt"] for s in samples]),
            "mask": torch.stack([s["initial_loss_mask"] for s in samples])}


def bench_training(args) -> None:
    torch.set_num_threads(args.threads)
    features = cpu_features()
    rates = train_step_rates(train_options(features.bf16_native), repeats=max(2, args.repeats // 5), seed=args.seed)
    reference = rates[next(iter(rates))]["samples_per_s"]
    print(f"DFNet training step, {args.threads} threads, CPU {features.capability}, bf16 native: "
          f"{features.bf16_native}; load average {os.getloadavg()[0]:.1f}")
    print(f"{'option':<24} {'batch':>5} {'s/step':>7} {'samples/s':>9} {'Mpix/s':>7} {'× first':>7}")
    for name, r in rates.items():
        print(f"{name:<24} {r['batch_size']:5d} {r['s_per_step']:7.2f} {r['samples_per_s']:9.2f} "
              f"{r['mpix_per_s']:7.3f} {r['samples_per_s'] / reference:7.2f}")
    loading = _loading(args.data) if args.data else {}
    for name, rate in loading.items():
        print(f"loading {name:<16} {rate:9.1f} samples/s")
    print(json.dumps({"train": {k: {"samples_per_s": round(r["samples_per_s"], 3), "s_per_step": round(r["s_per_step"], 3),
                                    "mpix_per_s": round(r["mpix_per_s"], 4)} for k, r in rates.items()},
                      "loading_samples_per_s": {k: round(v, 1) for k, v in loading.items()},
                      "threads": args.threads, **features.to_dict(), "train_precision": resolve_precision("auto"),
                      "load_avg_1min": round(os.getloadavg()[0], 2)}))


def _loading(root: Path) -> dict:
    from transcg.training_data import TransCGDataset

    with tempfile.TemporaryDirectory() as cache:
        png = TransCGDataset(root, "train", crop_size=(160, 128))
        cached = TransCGDataset(root, "train", crop_size=(160, 128), cache_dir=cache)
        cached.prepare_cache(progress=False)
        return {"from PNG": loading_rates(png), "from cache": loading_rates(cached)}


def _gflops(value) -> str:
    return "not native here" if value is None else f"{value:.0f} GFLOP/s"


def print_table(rows: dict, gflop: float, roof: dict, threads: int) -> None:
    print(f"DFNet 320×240 batch 1, {threads} threads, {gflop:.2f} GFLOP/frame; matmul roofline "
          f"fp32 {roof[torch.float32]:.0f} GFLOP/s, bf16 {_gflops(roof[torch.bfloat16])}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; OMP_WAIT_POLICY={omp_wait_policy()}")
    print(f"{'config':<15} {'ms/frame':>9} {'min ms':>7} {'CPU ms':>7} {'GFLOP/s':>8} {'of mm':>6} {'RMSE':>7} {'REL':>7} {'MAE':>7} "
          f"{'δ1.05':>6} {'δ1.10':>6} {'δ1.25':>6} {'rel.diff':>8} {'p99|Δ|mm':>8} {'max|Δ|mm':>8}")
    for name, r in rows.items():
        m = r["metrics"]
        print(f"{name:<15} {r['ms']:9.1f} {r['min_ms']:7.1f} {r['cpu_ms']:7.1f} {r['gflops_s']:8.0f} {r['gflops_s'] / r['roofline']:6.2f} {m['rmse']:7.4f} "
              f"{m['rel']:7.4f} {m['mae']:7.4f} {m['delta_1.05']:6.2f} {m['delta_1.10']:6.2f} {m['delta_1.25']:6.2f} "
              f"{r['rel_diff']:8.4f} {r['p99_abs_diff_mm']:8.2f} {r['max_abs_diff_mm']:8.2f}")


if __name__ == "__main__":
    main()
