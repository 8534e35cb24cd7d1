#!/usr/bin/env python
"""The paper's Table II on a TransCG-layout split: raw depth, the inpainting baseline and DFNet.

    python scripts/eval_dfnet.py --data-root data/sim-s48                     # shipped weights
    python scripts/eval_dfnet.py --data-root data/sim-s48 --methods raw inpaint dfnet dfnet_paper  # + the exact DFNet
    python scripts/eval_dfnet.py --data-root D --weights runs/dfnet/best.safetensors --error-maps out/maps
    python scripts/eval_dfnet.py --data-root D --methods dfnet --split val
    python scripts/eval_dfnet.py --data-root D --figure docs/dfnet_error_maps.png --figure-samples 108 180 171
    python scripts/eval_dfnet.py --data-root data/sim --official-checkpoint checkpoint.tar   # official DFNet
    python scripts/eval_dfnet.py --data-root <real TransCG> --weights runs/dfnet/best.safetensors  # sim → real
    python scripts/eval_dfnet.py --data-root D --depth docs/examples/my_completion.py:make_completion  # your network

One table per camera (D435-like, L515-like) and one for both together. Metrics (RMSE, REL, MAE in
metres; δ in %) on the transparent mask ∩ valid ground truth, per image then averaged, as the
official metrics compute them (``--region all``: on every valid ground-truth pixel instead, the
table and opaque clutter included, which is what a grasp planner's point cloud is made of); median ms per image at batch 1 (DFNet: the inference path at
``--precision``); peak memory (process RSS on CPU, allocated memory on CUDA) and model size for
DFNet. The inpainting row is the grasp pipeline's own baseline (``grasping.pipeline.inpaint_depth``).
``--markdown`` also prints the tables in Markdown. The last line is a JSON object with every figure.

Each set of weights is fed in its own input convention (``transcg.convention``, recorded in the
weights' JSON): ours in metres, weights converted from the official checkpoint
(``scripts/convert_official_dfnet.py``) or read directly with ``--official-checkpoint`` with the
official inference's preprocessing; their row is labelled "DFNet (official)". The ``dfnet`` row is
labelled with its architecture (the shipped weights are a ``GatedHeightDFNet``); ``dfnet_paper``
scores the packaged exact DFNet (``transcg/weights/dfnet_paper.safetensors``) beside it.

``--depth MODULE:FACTORY[,key=value]`` (repeatable) adds a row for your own depth-completion
network (``transcg.plugins``, docs/trials.md#your-own-depth-completion), labelled with its ``name``
and fed uint8 RGB, metres and the intrinsics at the working size. A plug-in that fails during
the evaluation loses its row only (the error is printed and kept in the JSON).
"""

import argparse
import json
from pathlib import Path

import torch

from grasping.pipeline import inpaint_depth
from transcg.convention import InputConvention, read_convention
from transcg.cpu import cpu_features, resolve_conv_path
from transcg.evaluate import (TABLE_HEADER, EvalConfig, error_map_collector, error_map_figure, error_map_writer,
                              evaluate_model, evaluate_predictor, table_row)
from transcg.fast_inference import resolve_dfnet_path
from transcg.gated_dfnet import GatedHeightDFNet
from transcg.infer import default_weights_path, paper_weights_path
from transcg.int8 import find_calibration
from transcg.io import atomic_write_png
from transcg.metrics import METRIC_NAMES
from transcg.weights_io import load_dfnet
from transcg.official import load_official_dfnet
from transcg.plugins import PluginFailure, completion_predictor, load_plugin
from transcg.cli import cli_errors

METHODS = ("raw", "inpaint", "dfnet", "dfnet_paper")
DEFAULT_METHODS = ("raw", "inpaint", "dfnet")
NAMES = {"raw": "raw sensor", "inpaint": "inpainting", "dfnet": "DFNet", "dfnet_paper": "DFNet (paper's)"}


def _raw(rgb, depth):
    return depth


def _inpaint(rgb, depth):
    return torch.from_numpy(inpaint_depth(depth[0].numpy()))[None]


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-root", required=True)
    source = p.add_mutually_exclusive_group()
    source.add_argument("--weights", type=Path, default=None, help="DFNet .safetensors (default: the shipped weights)")
    source.add_argument("--official-checkpoint", type=Path, default=None,
                        help="an official TransCG DFNet checkpoint (read with weights_only=True, official preprocessing)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--val-fraction", type=float, default=0.1, help="with --split val: as in training")
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=METHODS,
                   help="rows: raw, inpaint, dfnet (--weights, default the shipped network), dfnet_paper (the "
                        "packaged exact DFNet); default raw inpaint dfnet")
    p.add_argument("--cameras", type=int, nargs="+", default=[1, 2])
    p.add_argument("--scene-types", nargs="+", default=None, choices=("isolated", "cluttered"))
    p.add_argument("--image-size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    p.add_argument("--max-samples", type=int, default=None)
    p.add_argument("--precision", default="auto", choices=("fp32", "bf16", "int8", "winograd", "auto"),
                   help="DFNet's inference path (transcg.fast_inference); int8 uses the scales beside the weights")
    p.add_argument("--device", default="cpu", help="torch device of DFNet and of --depth plug-ins (cpu, cuda, ...)")
    p.add_argument("--depth", action="append", default=[], metavar="MODULE:FACTORY",
                   help="a row for your own depth-completion plug-in (transcg.plugins); repeatable")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--error-maps", type=Path, default=None, help="folder for Fig.5-like DFNet PNG strips")
    p.add_argument("--num", type=int, default=8, help="number of error-map strips")
    p.add_argument("--figure", type=Path, default=None, help="one PNG of DFNet error maps of --figure-samples")
    p.add_argument("--figure-samples", type=int, nargs="+", default=[0], help="sample indices for --figure")
    p.add_argument("--markdown", action="store_true", help="also print Markdown tables")
    p.add_argument("--region", default="mask", choices=("mask", "all"),
                   help="pixels scored: transparent mask (the paper's Table II) or all valid ground truth")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    config = EvalConfig(args.data_root, args.split, tuple(args.cameras),
                        tuple(args.scene_types) if args.scene_types else None, tuple(args.image_size),
                        max_samples=args.max_samples, precision=args.precision, device=args.device,
                        val_fraction=args.val_fraction, region=args.region)
    weights = args.official_checkpoint or args.weights or default_weights_path()
    networks = _networks(args, weights)
    convention = networks["dfnet"][1] if "dfnet" in networks else None
    names = dict(NAMES)
    if "dfnet" in networks:
        names["dfnet"] = "DFNet (official)" if convention.official else getattr(networks["dfnet"][0], "model_name", "DFNet")
    plugins = {spec: load_plugin(spec, device=args.device) for spec in args.depth}  # a bad one fails here
    names.update({spec: p.name for spec, p in plugins.items()})
    results, failed = {}, {}
    for method in args.methods:
        results[method] = _evaluate(method, args, config, *networks.get(method, (None, None, None)))
    for spec, plugin in plugins.items():
        try:
            results[spec] = evaluate_predictor(completion_predictor(plugin), config, with_intrinsics=True)
        except PluginFailure as err:  # this row is lost, not the others
            failed[spec] = str(err)
            print(f"error: {err}; its row is left out")
    rows = [m for m in [*args.methods, *plugins] if m in results]
    if not rows:
        raise ValueError("no method was evaluated: " + "; ".join(failed.values()))
    paths = {m: _inference_path(model, calibration, args) for m, (model, _, calibration) in networks.items()}
    precision = paths.get("dfnet", next(iter(paths.values()), None))
    groups = list(next(iter(results.values())))
    width = max(12, *(len(names[m]) for m in rows))
    pixels = "transparent mask" if args.region == "mask" else "all valid pixels"
    for group in groups:
        print(f"\n{group} ({args.split} split, {results[rows[0]][group]['num_images']} images, {pixels})")
        print(f"{'method':<{width}}" + TABLE_HEADER[12:])  # the header's first 12 characters: the method column
        for method in rows:
            print(table_row(names[method].ljust(width), results[method][group]))
    at = ", ".join(f"{names[m]} at {path}" for m, path in paths.items())
    print(f"({at or 'no network'} on {args.device}; memory = process RSS; CPU {cpu_features().capability})")
    if args.markdown:
        print(markdown(results, rows, groups, names))
    print(json.dumps({"split": args.split, "region": args.region, "data_root": str(args.data_root), "precision": precision,
                      "precisions": paths, "weights": str(weights), "input_convention": convention.kind if convention else None,
                      "results": results, "plugins": {s: {"name": p.name, "config": p.config} for s, p in plugins.items()},
                      "plugin_errors": failed}))


def _networks(args, weights) -> dict:
    """``{method: (network, input convention, int8 calibration or None)}`` for the DFNet rows asked
    for: ``dfnet`` from ``weights`` (official checkpoints in their convention, without int8 scales),
    ``dfnet_paper`` the packaged exact DFNet with its calibration."""
    networks = {}
    if "dfnet" in args.methods:
        if args.official_checkpoint is not None:
            networks["dfnet"] = (load_official_dfnet(weights)[0], InputConvention(kind="official"), None)
        else:
            model = load_dfnet(weights)
            networks["dfnet"] = (model, read_convention(weights), find_calibration(model, weights))
    if "dfnet_paper" in args.methods:
        paper = paper_weights_path()
        model = load_dfnet(paper)
        networks["dfnet_paper"] = (model, read_convention(paper), find_calibration(model, paper))
    return networks


def _inference_path(model, calibration, args) -> str:
    """The path a network's row ran: a variant's as ``transcg.fast_inference`` resolves it (fp32, or
    int8 with its calibration), DFNet's at ``--precision``."""
    if isinstance(model, GatedHeightDFNet):
        return resolve_dfnet_path(model, args.precision, args.device, int8_calibration=calibration)[0]
    return resolve_conv_path(args.precision, args.device, int8_calibrated=calibration is not None)


def _evaluate(method: str, args, config: EvalConfig, model, convention: InputConvention, calibration=None) -> dict:
    if model is None:
        return evaluate_predictor(_raw if method == "raw" else _inpaint, config)
    hooks = [error_map_writer(args.error_maps, args.num)] if args.error_maps else []
    if args.figure:
        collect, strips = error_map_collector(args.figure_samples)
        hooks.append(collect)

    def hook(i, sample, pred):
        for h in hooks:
            h(i, sample, pred)

    groups = evaluate_model(model, config, hook, convention, int8_calibration=calibration)
    if args.figure:
        atomic_write_png(args.figure, error_map_figure([strips[i] for i in sorted(strips)]))
    return groups


def markdown(results: dict, methods: list[str], groups: list[str], names: dict = NAMES) -> str:
    """The tables as Markdown (one row per camera group and method)."""
    lines = ["| camera | method | RMSE (m) | REL | MAE (m) | δ1.05 (%) | δ1.10 (%) | δ1.25 (%) | ms/frame | size MB |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for group in groups:
        for method in methods:
            r = results[method][group]
            vals = " | ".join(f"{r[m]:.3f}" if i < 3 else f"{r[m]:.2f}" for i, m in enumerate(METRIC_NAMES))
            size = f"{r['size_mb']:.2f}" if r.get("size_mb") else "-"
            lines.append(f"| {group} | {names[method]} | {vals} | {r['ms_per_image']:.1f} | {size} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
