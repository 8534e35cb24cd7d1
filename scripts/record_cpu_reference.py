"""Record, or check against, the cross-CPU reference arrays of the generator's micro dataset.

    python scripts/record_cpu_reference.py                 # re-record tests/data/micro_reference.npz
    python scripts/record_cpu_reference.py --dataset DIR   # ... from a micro dataset already generated
    python scripts/record_cpu_reference.py --check         # generate, print the spread, write nothing
    python scripts/record_cpu_reference.py --check --dataset DIR   # the spread of a dataset on disk

Whoever changes what the generator writes (the renderer, a sensor model, the pose files, the
layout) re-records with the first command; the check on another CPU prints what
``tests/test_generate.py::test_close_to_the_cpu_reference_arrays`` compares (docs/cpu.md#the-generator-on-every-cpu).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from sim.generate import ManifestMismatchError
from sim.generate.reference import (REFERENCE_CONFIG, generate_arrays, load_reference, record_reference,
                                    reference_arrays, reference_config, save_reference, spread)
from sim.generate.runner import check_manifest
from transcg.cli import cli_errors, positive_int

DEFAULT = Path(__file__).resolve().parents[1] / "tests" / "data" / "micro_reference.npz"


def _dataset_arrays(root: Path) -> dict:
    """The arrays of a dataset generated with :data:`REFERENCE_CONFIG` (ValueError otherwise)."""
    if not (root / "generation.json").is_file():
        raise FileNotFoundError(2, "no generated dataset here (generation.json missing)", str(root))
    try:
        check_manifest(root, REFERENCE_CONFIG)
    except ManifestMismatchError as err:
        raise ValueError(f"not the reference configuration: {err}") from None
    return reference_arrays(root)


@cli_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=DEFAULT, help=f"the .npz file (default {DEFAULT})")
    ap.add_argument("--check", action="store_true", help="compare with the reference instead of recording it")
    ap.add_argument("--dataset", type=Path, help="an existing micro dataset folder instead of a fresh run")
    ap.add_argument("--workers", type=positive_int, default=1, help="generator worker processes")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if not args.check:
        path = (save_reference(args.reference, _dataset_arrays(args.dataset), REFERENCE_CONFIG) if args.dataset
                else record_reference(args.reference, REFERENCE_CONFIG, args.workers))
        print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB) in {time.perf_counter() - t0:.0f} s")
        return 0
    ref, header = load_reference(args.reference)
    fresh = reference_arrays(args.dataset) if args.dataset else generate_arrays(reference_config(header), args.workers)
    print(json.dumps({k: round(v, 9) for k, v in spread(fresh, ref).items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
