#!/usr/bin/env python
"""Score depth-completion weights against the raw sensor on the same frames: the glass, the whole
image, and where the completion is worse than raw (docs/dfnet.md#gated-height-dfnet).

    python scripts/compare_dfnet.py --data-root data/cmp-trials --split val \\
        --weights runs/cmp-a/best.safetensors runs/cmp-c/best.safetensors
    python scripts/compare_dfnet.py --data-root data/standing-trials \\
        --extra-data-roots data/standing-trials-s1{2,3,4,5,6} --weights runs/standing/best.safetensors

Per set of weights (fp32 eager, intrinsics of each frame passed to a GatedHeightDFNet), on every
frame of the split at the working size: glass RMSE / MAE (transparent mask ∩ valid ground truth, per
image then averaged, as Table II), whole-image RMSE (every valid ground-truth pixel), and "worse
than raw": the share of pixels where raw depth was valid and the completion's error exceeds raw's
by more than ``--margin`` (1 cm), over the whole image and off the glass; and phantoms (more than
3 cm in front of the truth, :mod:`transcg.phantoms`) as a share of the glass, of an 8 px ring
around it and of the rest. One row per weights file, the raw sensor's first; then the glass error
by the truth's height above the table (the plane fitted to the ground truth;
:class:`transcg.metrics.HeightBandErrors`): RMSE and median signed error per band, where a network
that regresses to the mean height puts the tall glasses' shoulders behind the truth; and the glass
RMSE by the camera's tilt from the table's normal (:class:`transcg.metrics.TiltBandErrors`). The last line
is JSON.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from transcg.cli import cli_errors
from transcg.infer import FLIPS, combine_mirrored
from transcg.metrics import HeightBandErrors, MetricAccumulator, TiltBandErrors
from transcg.phantoms import REGIONS, phantom_counts
from transcg.table_plane import camera_tilt_deg, fit_table_plane, height_from_depth, pixel_rays
from transcg.weights_io import load_dfnet
from transcg.train import model_inputs
from transcg.training_data import TransCGDataset


def _frames(args):
    frames = []
    for root in (args.data_root, *args.extra_data_roots):
        ds = TransCGDataset(root, split=args.split, cameras=tuple(args.cameras), augment=False,
                            val_fraction=args.val_fraction, loss_region="all", with_plane=False)
        frames += [ds[i] for i in range(len(ds))]
    frames = frames if args.max_samples is None else frames[:args.max_samples]
    for f in frames:
        f["height_gt"], tilt = _truth_geometry(f)
        f["tilt_deg"] = torch.tensor(tilt)  # a tensor, as every field a predictor batches
    return frames


def _truth_geometry(frame) -> tuple[torch.Tensor, float]:
    """(H, W) metres above the table of each pixel's true point, and the camera's tilt in degrees,
    from the plane fitted to the ground truth (the table fills most of a frame); NaN where the fit
    fails."""
    gt = frame["depth_gt"].double()
    fx, fy, cx, cy = (float(frame[k]) for k in ("fx", "fy", "cx", "cy"))
    plane = fit_table_plane(gt.numpy(), np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
    if not plane.ok:
        return torch.full(gt.shape, float("nan")), float("nan")
    rays = pixel_rays(fx, fy, cx, cy, *gt.shape, like=gt)
    heights = height_from_depth(gt[None], torch.from_numpy(plane.as_array()).to(gt)[None], rays)[0]
    return heights, camera_tilt_deg(plane)


def _score(predict, frames, margin: float) -> dict:
    glass, whole, bands, tilts = MetricAccumulator(), MetricAccumulator(), HeightBandErrors(), TiltBandErrors()
    worse, worse_off, counted, counted_off = 0, 0, 0, 0
    phantoms = {region: [0, 0] for region in REGIONS}
    for f in frames:
        pred = predict(f)
        gt, raw, mask, valid = f["depth_gt"], f["depth"], f["depth_gt_mask"], f["zero_mask"]
        glass.update(pred[None], gt[None], f["initial_loss_mask"][None])
        bands.update(pred, gt, f["initial_loss_mask"], f["height_gt"])
        tilts.update(pred, gt, f["initial_loss_mask"], float(f["tilt_deg"]))
        whole.update(pred[None], gt[None], valid[None])
        both = valid & (raw > 0)
        bad = both & ((pred - gt).abs() > (raw - gt).abs() + margin)
        worse, counted = worse + int(bad.sum()), counted + int(both.sum())
        worse_off, counted_off = worse_off + int((bad & ~mask).sum()), counted_off + int((both & ~mask).sum())
        for region, (n, of) in phantom_counts(pred.numpy(), gt.numpy(), mask.numpy(), valid.numpy()).items():
            phantoms[region][0] += n
            phantoms[region][1] += of
    g, w = glass.compute(), whole.compute()
    return {"glass_rmse": g["rmse"], "glass_mae": g["mae"], "whole_rmse": w["rmse"], "whole_mae": w["mae"],
            "worse_than_raw": worse / max(counted, 1), "worse_than_raw_off_glass": worse_off / max(counted_off, 1),
            **{f"phantoms_{region}": n / max(of, 1) for region, (n, of) in phantoms.items()},
            "by_height": bands.compute(), "by_tilt": tilts.compute(), "frames": len(frames)}


def _predictor(path: Path, flip: str = "off"):
    model = load_dfnet(path).eval()

    @torch.no_grad()
    def once(batch, mirrored: bool):
        if mirrored:  # the mirror image's camera: cx about the image's centre column
            width = batch["depth"].shape[-1]
            batch = {**batch, "rgb": batch["rgb"].flip(-1), "depth": batch["depth"].flip(-1),
                     "cx": (width - 1) - batch["cx"]}
        out = model(batch["rgb"], batch["depth"], **model_inputs(model, batch))[0].float()
        return out.flip(-1) if mirrored else out

    def predict(f):
        # (no fitted plane: one fitted to the depth would not fit its mirror image; the network fits its own)
        batch = {k: v[None] for k, v in f.items() if k not in ("plane", "plane_ok")}
        if flip == "off":
            return once(batch, False)
        return combine_mirrored(once(batch, False), once(batch, True), flip)

    return predict


def _print_tilts(rows: dict) -> None:
    bands = next(iter(rows.values()))["by_tilt"]
    heads = [f"{b['from_deg']:.0f}-{b['to_deg']:.0f} deg ({b['frames']})" for b in bands]
    print("glass RMSE per image by the camera's tilt from the table's normal (frames), mean over the images")
    print(f"{'depth':<48} " + " ".join(f"{h:>15}" for h in heads))
    for name, r in rows.items():
        print(f"{name[-48:]:<48} " + " ".join(f"{b['rmse']:>15.4f}" for b in r["by_tilt"]))


def _print_bands(rows: dict) -> None:
    bands = next(iter(rows.values()))["by_height"]
    heads = [f"{100 * b['from_m']:.0f}-{100 * b['to_m']:.0f} cm" if np.isfinite(b["to_m"]) else
             f">{100 * b['from_m']:.0f} cm" for b in bands]
    print("glass by the truth's height above the table: RMSE / median error (m; + = behind the truth)")
    print(f"{'depth':<48} " + " ".join(f"{h:>15}" for h in heads))
    print(f"{'(share of the glass)':<48} " + " ".join(f"{100 * b['share']:>14.1f}%" for b in bands))
    for name, r in rows.items():
        print(f"{name[-48:]:<48} " + " ".join(f"{b['rmse']:>7.3f}/{b['median_error']:+.3f}" for b in r["by_height"]))


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", required=True)
    p.add_argument("--extra-data-roots", nargs="*", default=[],
                   help="more datasets whose frames of the same split are scored too (as train_dfnet.py's)")
    p.add_argument("--weights", type=Path, nargs="+", required=True)
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--cameras", type=int, nargs="+", default=[1, 2])
    p.add_argument("--max-samples", type=int, default=None)
    p.add_argument("--margin", type=float, default=0.01, help="metres by which an error must exceed raw's")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--flip", default="off", choices=FLIPS,
                   help="also predict on the mirror image and combine per pixel: mean, or the deeper of the two")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    frames = _frames(args)
    rows = {"raw": _score(lambda f: f["depth"], frames, args.margin)}
    for path in args.weights:
        rows[str(path) + ("" if args.flip == "off" else f" (flip {args.flip})")] = _score(
            _predictor(path, args.flip), frames, args.margin)
    print(f"{'depth':<48} {'glass RMSE':>10} {'glass MAE':>9} {'whole RMSE':>10} {'worse>raw':>9} {'off glass':>9}"
          f" | phantoms: {'glass':>6} {'ring':>6} {'else':>6}")
    for name, r in rows.items():
        print(f"{name[-48:]:<48} {r['glass_rmse']:>10.4f} {r['glass_mae']:>9.4f} {r['whole_rmse']:>10.4f} "
              f"{100 * r['worse_than_raw']:>8.2f}% {100 * r['worse_than_raw_off_glass']:>8.2f}% |          "
              + " ".join(f"{100 * r[f'phantoms_{region}']:>5.1f}%" for region in REGIONS))
    _print_bands(rows)
    _print_tilts(rows)
    print(json.dumps({"data_root": args.data_root, "split": args.split, "rows": rows},
                     default=lambda v: float(v) if isinstance(v, np.floating) else str(v)))


if __name__ == "__main__":
    main()
