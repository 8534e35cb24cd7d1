#!/usr/bin/env python
"""Calibrate DFNet's int8 path (``transcg.int8``) on training frames; write the scales beside the weights.

    python scripts/calibrate_int8.py --data-root data/sim-s48            # -> transcg/weights/dfnet_paper.int8.json
    python scripts/calibrate_int8.py --data-root D --weights runs/dfnet/best.safetensors   # -> runs/dfnet/best.int8.json
    python scripts/calibrate_int8.py --data-root D --eval-samples 0      # calibrate only

The calibration frames are ``--frames`` (16) samples spread evenly over the train split (the order of
``transcg.layout.sample_index``: scene by scene, both cameras), read and preprocessed as training
and evaluation read them (``TransCGDataset`` at the working size, no augmentation). The int8
network's activation scales measured on them go to ``<weights stem>.int8.json``, with a fingerprint
of the weights; ``DepthCompleter`` and ``build_inference_model`` use them from then on, and
``precision="auto"`` picks int8 on CPUs without native bf16 only for weights that have them.

Then, unless ``--eval-samples 0``, int8 and fp32 (eager) are scored on the test split (all of it, or
its first ``--eval-samples`` frames) through the same code (``transcg.evaluate.evaluate_predictor``),
and the six metrics of both and their relative differences are printed and stored in the file's
``info``. The last line is one JSON object.
"""

import argparse
import json
import time
from pathlib import Path

import torch

from transcg.benchmark import max_relative_metric_diff
from transcg.cli import cli_errors
from transcg.convention import read_convention
from transcg.evaluate import EvalConfig, evaluate_predictor, network_predictor
from transcg.infer import paper_weights_path
from transcg.int8 import Int8Config, build_int8_dfnet, calibrate, calibration_path
from transcg.metrics import METRIC_NAMES
from transcg.weights_io import load_dfnet
from transcg.training_data import TransCGDataset


def spread(n_items: int, count: int | None) -> list[int]:
    """``count`` indices spread evenly over ``range(n_items)`` (all of them for None or count >= n)."""
    if count is None or count >= n_items:
        return list(range(n_items))
    return [round(i * (n_items - 1) / max(count - 1, 1)) for i in range(count)]


def calibration_frames(root, count: int, size: tuple[int, int]) -> tuple[list, list]:
    """(rgb (1,3,H,W), depth (1,H,W)) pairs of ``count`` training samples, and their (scene, view, camera)."""
    dataset = TransCGDataset(root, "train", image_size=size, augment=False)
    if not len(dataset):
        raise ValueError(f"{root}: the train split has no samples")
    picked = spread(len(dataset), count)
    frames = [(s["rgb"][None], s["depth"][None]) for s in (dataset[i] for i in picked)]
    return frames, [list(dataset.samples[i][:3]) for i in picked]


def evaluate_pair(model, net, root, count: int | None, size: tuple[int, int]) -> dict:
    """The six metrics of fp32 (eager) and int8 on the first ``count`` test samples (None: all) and
    their relative differences, both through :func:`transcg.evaluate.evaluate_predictor`."""
    config = EvalConfig(str(root), "test", image_size=size, max_samples=count)
    # a variant is rayed through each frame's own camera (network_predictor)
    fp32 = evaluate_predictor(network_predictor(model), config, with_intrinsics=True)["all"]
    int8 = evaluate_predictor(network_predictor(net), config, with_intrinsics=True)["all"]
    return {"samples": fp32["num_images"], "fp32": {k: fp32[k] for k in METRIC_NAMES},
            "int8": {k: int8[k] for k in METRIC_NAMES},
            "relative_diff": {k: (int8[k] - fp32[k]) / fp32[k] for k in METRIC_NAMES},
            "max_relative_metric_diff": max_relative_metric_diff(int8, fp32),
            "ms_per_image": {"fp32": fp32["ms_per_image"], "int8": int8["ms_per_image"]}}


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", type=Path, required=True, help="a TransCG-layout dataset (train and test splits)")
    p.add_argument("--weights", type=Path, default=None, help="DFNet .safetensors (default: the packaged exact DFNet, transcg/weights/dfnet_paper.safetensors; the shipped variant runs fp32)")
    p.add_argument("--frames", type=int, default=16, help="calibration frames from the train split")
    p.add_argument("--eval-samples", type=int, default=None, help="first test frames to compare on (default all; 0: none)")
    p.add_argument("--image-size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    p.add_argument("--out", type=Path, default=None, help="default: <weights stem>.int8.json beside the weights")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = p.parse_args(argv)
    if args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    if args.threads:
        torch.set_num_threads(args.threads)
    weights = args.weights or paper_weights_path()
    if read_convention(weights).official:
        raise ValueError(f"{weights} uses the official input convention (normalised depth); calibrating it "
                         "on metre depth would measure the wrong ranges, and this script does not normalise")
    model = load_dfnet(weights)
    size = tuple(args.image_size)
    start = time.perf_counter()
    frames, which = calibration_frames(args.data_root, args.frames, size)
    calibration = calibrate(model, frames, Int8Config(), info={
        "data_root": str(args.data_root), "split": "train", "samples": which, "image_size": list(size),
        "weights": weights.name})
    seconds = time.perf_counter() - start
    print(f"calibrated {len(calibration.scales)} int8 activations on {len(frames)} train frames in {seconds:.0f} s")
    comparison = {}
    if args.eval_samples != 0:
        net = build_int8_dfnet(model, calibration)
        with torch.inference_mode():
            comparison = evaluate_pair(model, net, args.data_root, args.eval_samples, size)
        calibration.info["test_comparison"] = comparison
        print(f"test split, {comparison['samples']} frames: {'metric':<11} {'fp32':>9} {'int8':>9} {'rel. diff':>9}")
        for k in METRIC_NAMES:
            print(f"{'':>30}{k:<11} {comparison['fp32'][k]:9.4f} {comparison['int8'][k]:9.4f} "
                  f"{comparison['relative_diff'][k]:+9.4f}")
        print(f"largest relative difference (bench floors): {comparison['max_relative_metric_diff']:.4f}")
    out = args.out or calibration_path(weights)
    calibration.save(out)
    print(json.dumps({"out": str(out), "frames": len(frames), "activations": len(calibration.scales),
                      "seconds": round(seconds, 1), "comparison": comparison}))


if __name__ == "__main__":
    main()
