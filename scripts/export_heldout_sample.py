#!/usr/bin/env python
"""Package held-out frames for int8 calibration of any DFNet weights (``transcg.int8.auto_calibrate``).

    python scripts/export_heldout_sample.py --data-root data/sim-heldout --frames 16   # -> transcg/weights/dfnet_heldout.npz

The dataset should be one that no shipped or user weights were trained on (a fresh seed of the
generator). ``--frames`` samples are spread evenly over its train and test splits (both cameras),
preprocessed as DFNet sees them (``transcg.training_data.TransCGDataset`` at 320×240, no augmentation)
and stored compactly: ``rgb`` (N,H,W,3) uint8, ``depth`` and ``depth_gt`` (N,H,W) uint16 at
``depth_scale`` units per metre, ``mask`` (N,H,W) bool (transparent ∩ valid ground truth, the
metrics' pixels), and where each frame came from. The last line is one JSON object.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from transcg.cli import cli_errors, positive_int
from transcg.int8 import heldout_sample_path
from transcg.io import atomic_path
from transcg.training_data import TransCGDataset

#: uint16 steps per metre (0.25 mm, as the L515's PNGs): 16 m fit, and the rounding is far below DFNet's error.
DEPTH_SCALE = 4000.0


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", type=Path, required=True, help="a TransCG-layout dataset no weights were trained on")
    p.add_argument("--frames", type=positive_int, default=16)
    p.add_argument("--out", type=Path, default=heldout_sample_path())
    args = p.parse_args(argv)
    samples, source = [], []
    datasets = [TransCGDataset(args.data_root, split, augment=False) for split in ("train", "test")]
    index = [(d, i) for d in datasets for i in range(len(d))]
    if not index:
        raise ValueError(f"{args.data_root}: no samples in its train and test splits")
    picked = [index[round(k * (len(index) - 1) / max(args.frames - 1, 1))] for k in range(min(args.frames, len(index)))]
    for dataset, i in picked:
        samples.append(dataset[i])
        source.append(list(dataset.samples[i][:3]))
    to_u16 = lambda t: np.clip(np.round(t.numpy() * DEPTH_SCALE), 0, 65535).astype(np.uint16)  # noqa: E731
    with atomic_path(args.out, suffix=".npz") as tmp:
        np.savez_compressed(tmp, rgb=np.stack([(s["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                                               for s in samples]),
                            depth=np.stack([to_u16(s["depth"]) for s in samples]),
                            depth_gt=np.stack([to_u16(s["depth_gt"]) for s in samples]),
                            mask=np.stack([s["initial_loss_mask"].numpy() for s in samples]),
                            depth_scale=DEPTH_SCALE,
                            source=json.dumps({"data_root": str(args.data_root), "samples": source}))
    print(json.dumps({"out": str(args.out), "frames": len(samples), "bytes": args.out.stat().st_size}))


if __name__ == "__main__":
    main()
