#!/usr/bin/env python
"""Train DFNet on a TransCG-layout dataset (the paper's schedule by default).

    python scripts/train_dfnet.py --data-root data/transcg --out-dir runs/dfnet
    python scripts/train_dfnet.py --config my.json --epochs 10 --batch-size 8
    torchrun --nproc_per_node 4 scripts/train_dfnet.py --data-root ... --out-dir ...   # DDP

Every field of ``transcg.train_config.TrainConfig`` is a flag (``--max-steps-per-epoch``, ``--no-augment``,
``--milestones 5 15 25 35``, ``--model '{"hidden": 64}'``); a JSON ``--config`` file gives defaults
that the flags override. Re-running the same command resumes from the last checkpoint.
"""

import argparse
import dataclasses
import json
import os
import sys
import typing
from pathlib import Path

# libgomp reads this once, when torch loads: spinning OpenMP threads waste a shared machine's
# cores (see transcg.train); the user's own setting wins
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from transcg.train import train  # noqa: E402
from transcg.train_config import TrainConfig
from transcg.cli import cli_errors


def _add_field(parser: argparse.ArgumentParser, f: dataclasses.Field, hints: dict) -> None:
    flag = "--" + f.name.replace("_", "-")
    kind = hints[f.name]
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind is bool:
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
    elif kind is dict or dict in args:
        parser.add_argument(flag, type=json.loads, default=None, help="JSON object")
    elif origin is tuple or tuple in (typing.get_origin(a) for a in args):
        inner = next((a for a in args if typing.get_origin(a) is tuple), kind)
        elem = typing.get_args(inner)[0] if typing.get_args(inner) else str
        parser.add_argument(flag, type=elem, nargs="+", default=None)
    else:
        base = next((a for a in args if a is not type(None)), kind) if args else kind
        parser.add_argument(flag, type=base, default=None)


@cli_errors
def main(argv=None) -> None:
    hints = typing.get_type_hints(TrainConfig)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, help="JSON file with TrainConfig values")
    for f in dataclasses.fields(TrainConfig):
        _add_field(parser, f, hints)
    args = parser.parse_args(argv)
    values = json.loads(args.config.read_text()) if args.config else {}
    values.update({f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                   if getattr(args, f.name) is not None})
    missing = [k for k in ("data_root", "out_dir") if k not in values]
    if missing:
        parser.error("missing " + ", ".join("--" + k.replace("_", "-") for k in missing))
    row = train(TrainConfig.from_dict(values))
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()
    # one write per line: under torchrun both ranks share stdout, and print() writes the text and
    # the newline separately, so two ranks' lines could interleave
    sys.stdout.write(json.dumps(row) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
