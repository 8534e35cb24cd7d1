#!/usr/bin/env python
"""Recompute a DFNet weights file's BatchNorm statistics on full-size training frames ("precise BN").

Weights trained on crops carry BatchNorm running averages of crop batches (docs/dfnet.md#precise-batchnorm-statistics);
training now recalibrates before every evaluation (``TrainConfig.bn_recalibration_frames``), and this
script does the same for weights written before that, or on other data:

    python scripts/recalibrate_bn.py --weights runs/standing-e81.safetensors --out runs/standing-e81-pbn.safetensors

The frames are the weights' own run's training frames (the ``train_config`` in their metadata:
data roots, image size, cameras, depth range) unless ``--data-root`` names others; ``--frames`` of
them, evenly spaced. Only the BatchNorm buffers change. The output's metadata adds
``bn_recalibration`` (frames, data roots, source file).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from transcg.cli import cli_errors, positive_int
from transcg.train import calibration_set, recalibrate
from transcg.train_config import TrainConfig
from transcg.weights_io import load_dfnet, save_weights, weights_config


def _config(args, metadata: dict) -> TrainConfig:
    """The training config whose frames calibrate: the weights' own, or ``--data-root``'s defaults."""
    own = metadata.get("train_config")
    if own is None and args.data_root is None:
        raise ValueError(f"{args.weights} records no training run (no train_config in its metadata): "
                         f"name the frames with --data-root")
    config = TrainConfig.from_dict(own) if own is not None else TrainConfig(data_root=args.data_root, out_dir=".")
    if args.data_root is not None:
        config = dataclasses.replace(config, data_root=args.data_root, extra_data_roots=tuple(args.extra_data_roots),
                                     cache_dir=None)
    return dataclasses.replace(config, bn_recalibration_frames=args.frames)


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", type=Path, required=True, help="the weights to recalibrate (.safetensors)")
    p.add_argument("--out", type=Path, required=True, help="where to write the recalibrated weights")
    p.add_argument("--data-root", default=None, help="frames from this dataset instead of the weights' own run's")
    p.add_argument("--extra-data-roots", nargs="*", default=[], help="with --data-root: more datasets")
    p.add_argument("--frames", type=positive_int, default=32, help="training frames to average over")
    p.add_argument("--batch-size", type=positive_int, default=4)
    p.add_argument("--threads", type=positive_int, default=None)
    args = p.parse_args(argv)
    if args.out.resolve() == args.weights.resolve():
        raise ValueError(f"--out {args.out} is the input: write the recalibrated weights beside it")
    if args.threads:
        torch.set_num_threads(args.threads)
    metadata = weights_config(args.weights).get("metadata") or {}
    model = load_dfnet(args.weights)
    config = _config(args, metadata)
    frames = recalibrate(model, calibration_set(config), torch.device("cpu"), args.batch_size)
    roots = [config.data_root, *config.extra_data_roots]
    save_weights(model, args.out, metadata={**metadata, "bn_recalibration": {
        "frames": frames, "data_roots": roots, "source": str(args.weights)}})
    print(f"{args.out}: BatchNorm statistics of {frames} frames of {', '.join(roots)}")


if __name__ == "__main__":
    main()
