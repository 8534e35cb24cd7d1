#!/usr/bin/env python
"""Image error and time of the renderer, raw and denoised: RMSE (8-bit sRGB) to a 512-spp reference.

    python scripts/bench_render_noise.py [--configs transparent_shadows:1 transparent_shadows:2 ...]
                                         [--denoisers high fast] [--size 320x180]
                                         [--reference-spp 512] [--repeats 3]

One view of a cluttered generated scene (glass, frosted and opaque objects). For each
INTEGRATOR:SPP the raw image and the image denoised by Intel Open Image Denoise at each
``--denoisers`` quality (none: ``--denoisers`` with no value); the error on the whole image, on
the transparent-object mask and on its 2-px edge band; seconds per image (render, + denoiser).
Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json

from transcg.cli import cli_errors, image_size


def _config(text: str) -> tuple[str, int]:
    name, _, spp = text.partition(":")
    if name not in ("transparent_shadows", "path") or not spp.isdigit():
        raise argparse.ArgumentTypeError(f"expected INTEGRATOR:SPP (transparent_shadows or path), got {text!r}")
    return name, int(spp)


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", nargs="+", type=_config,
                   default=[("transparent_shadows", s) for s in (1, 2, 4, 8, 12)])
    p.add_argument("--denoisers", nargs="*", default=["high", "fast"], choices=["high", "balanced", "fast"],
                   help="OIDN qualities to denoise each image with (none: raw images only)")
    p.add_argument("--size", type=image_size, default=(320, 180))
    p.add_argument("--reference-spp", type=int, default=512)
    p.add_argument("--repeats", type=int, default=3, help="seeds per row (errors: mean, times: median)")
    args = p.parse_args(argv)
    from sim.render.bench import noise_study

    if args.repeats < 1 or args.reference_spp < 1:
        raise ValueError("--repeats and --reference-spp must be >= 1")
    records = noise_study(args.configs, args.size, args.reference_spp, tuple(args.denoisers), repeats=args.repeats)
    print(f"{'integrator':<20} {'spp':>5} {'denoiser':>8} {'rmse8':>7} {'mask':>7} {'edge':>7} "
          f"{'s/image':>8} {'render':>7} {'denoise':>7}")
    for r in records:
        print(f"{r['integrator']:<20} {r['spp']:>5} {r['denoiser'] or '-':>8} {r['rmse8']:>7.2f} "
              f"{r['rmse8_mask']:>7.2f} {r['rmse8_edge']:>7.2f} {r['seconds']:>8.3f} {r['render_s']:>7.3f} "
              f"{r['denoise_s']:>7.3f}")
    print(json.dumps({f"{r['integrator']}@{r['spp']}" + (f"+oidn_{r['denoiser']}" if r["denoiser"] else ""):
                      {k: round(r[k], 4) for k in ("rmse8", "rmse8_mask", "rmse8_edge", "seconds", "render_s", "denoise_s")}
                      for r in records}))


if __name__ == "__main__":
    main()
