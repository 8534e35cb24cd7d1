#!/usr/bin/env python
"""Benchmark Mitsuba rendering: median seconds per viewpoint, per variant, scene, size and stage.

Runs every requested variant (default: those of llvm_ad_rgb and scalar_rgb this Mitsuba build
has) in its own subprocess (the variant is fixed per process), prints a table and ends with one
JSON line. Example: ``python scripts/bench_render.py --repeats 2``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from transcg.cli import cli_errors, image_size


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument("--variants", nargs="+", default=None,
                   help="Mitsuba variants (default: llvm_ad_rgb and scalar_rgb where available)")
    p.add_argument("--sizes", nargs="+", type=image_size, default=[(640, 360), (320, 240)], help="WxH render sizes")
    p.add_argument("--scenes", nargs="+", default=["isolated", "cluttered"], choices=["isolated", "cluttered"])
    p.add_argument("--qualities", nargs="+", default=["default", "preview"], choices=["default", "preview"])
    p.add_argument("--raw-spp", nargs="*", type=int, default=[12],
                   help="also time undenoised RGB at these spp (12: the default before denoising)")
    p.add_argument("--repeats", type=int, default=2, help="viewpoints timed per cell (median)")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def _default_variants() -> list[str]:
    import mitsuba as mi

    from sim.mitsuba_setup import _llvm_ok

    have = set(mi.variants())
    return [v for v in ("llvm_ad_rgb", "scalar_rgb") if v in have and (v != "llvm_ad_rgb" or _llvm_ok())]


@cli_errors
def main(argv=None) -> None:
    args = _parse(argv)
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.worker:
        from sim.render.bench import bench_variant

        recs = bench_variant(args.sizes, args.scenes, args.qualities, args.repeats, args.seed, args.raw_spp)
        print("RECORDS " + json.dumps(recs))
        return
    from sim.render.bench import format_table

    records = []
    for variant in args.variants or _default_variants():
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--sizes", *(f"{w}x{h}" for w, h in args.sizes), "--scenes",
               *args.scenes, "--qualities", *args.qualities, "--repeats", str(args.repeats),
               "--seed", str(args.seed), "--raw-spp", *map(str, args.raw_spp)]
        print(f"[bench_render] {variant} ...", file=sys.stderr, flush=True)
        out = subprocess.run(cmd, env={**os.environ, "TRANSCG_MI_VARIANT": variant},
                             capture_output=True, text=True)
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RECORDS ")]
        if out.returncode != 0 or not lines:
            print(f"[bench_render] {variant} failed:\n{out.stderr[-2000:]}", file=sys.stderr)
            continue
        records += json.loads(lines[-1][len("RECORDS "):])
    print(format_table(records))
    summary = {f"{r['variant']}/{r['scene']}/{r['size']}/{r['stage']}": round(r["seconds"], 4) for r in records}
    summary["spp"] = {r["stage"]: r["spp"] for r in records}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
