#!/usr/bin/env python
"""Convert the official TransCG DFNet checkpoint to this project's safetensors weights.

    python scripts/convert_official_dfnet.py checkpoint.tar --out weights/dfnet-official.safetensors

The checkpoint is read with ``torch.load(weights_only=True)``: a file that needs pickle to load is
refused. Every tensor must map onto our DFNet with the same shape; errors name the missing,
unexpected or mis-shaped keys. The config JSON written beside the weights records the official
input convention, so ``DepthCompleter`` and ``scripts/eval_dfnet.py --weights`` apply the official
preprocessing (range, mean ± c·std, nearest-neighbour hole filling, per-image min–max) by themselves.
"""

import argparse
import sys
from pathlib import Path

from transcg.convention import InputConvention
from transcg.model import count_parameters
from transcg.weights_io import weights_config_path
from transcg.official import convert_official_checkpoint
from transcg.cli import cli_errors


@cli_errors
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="official checkpoint (torch.save dict with 'model_state_dict')")
    p.add_argument("--out", type=Path, required=True, help="output .safetensors (its .json is written beside it)")
    p.add_argument("--depth-min", type=float, default=0.3, help="official inference depth_min, metres")
    p.add_argument("--depth-max", type=float, default=1.5, help="official inference depth_max, metres")
    p.add_argument("--depth-norm", type=float, default=1.0, help="official inference depth_norm")
    args = p.parse_args(argv)
    if args.out.suffix != ".safetensors":
        p.error(f"--out must end in .safetensors, got {args.out}")
    convention = InputConvention(kind="official", depth_min=args.depth_min, depth_max=args.depth_max,
                                 depth_norm=args.depth_norm)
    model = convert_official_checkpoint(args.checkpoint, args.out, convention)  # errors: one line (cli_errors)
    print(f"wrote {args.out} and {weights_config_path(args.out)}: DFNet{model.config}, "
          f"{count_parameters(model):,} parameters, input convention 'official'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
