#!/usr/bin/env python
"""Does DFNet complete as well from the grid-rendered RGB (``--network-rgb``) as from a full render?

    python scripts/compare_network_rgb.py --data-root data/standing-trials [--views 16] [--quality preview]

For views of a generated dataset (its ``scene.json`` and trajectory, the D435 camera), renders the
RGB three times at the trials' quality: in full at two seeds (their difference is the Monte Carlo
spread a network sees between two captures anyway) and on the network's grid
(``sim.render.Renderer.render_rgb(grid=transcg.infer.WORKING_SIZE)``) at the first seed. Runs the
shipped network (``--depth dfnet``'s weights, or ``--weights``) on each beside the view's raw D435
depth from the dataset and prints, per variant, the median render time and the glass RMSE
(``grasping.depth_sources.glass_rmse``, m) against the dataset's exact depth: mean over views, and
the mean absolute per-view difference to the first full render. Then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from transcg.cli import cli_errors, positive_int


def compare(data_root: Path, views: int, quality: str, weights=None, seed: int = 0) -> dict:
    """The figures of the module docstring for the first ``views`` (scene, viewpoint) pairs."""
    from grasping.depth_sources import glass_rmse
    from sim.generate.worker import scene_json_path, trajectory_path
    from sim.render import RenderConfig, Renderer
    from sim.scene import Scene
    from transcg.geometry import D435
    from transcg.infer import WORKING_SIZE, DepthCompleter, default_weights_path
    from transcg.layout import read_sample

    pairs = _views(data_root, views)  # before the network and the renderer load: a bad root fails at once
    completer = DepthCompleter(weights=str(weights or default_weights_path()))
    renderer = Renderer(RenderConfig(quality=quality))
    variants = {"full": {}, "full, other seed": {"seed": 1}, "grid": {"grid": tuple(WORKING_SIZE)}}
    rmse = {name: [] for name in variants}
    secs = {name: [] for name in variants}
    for scene_id, pid in pairs:
        scene = Scene.from_json(scene_json_path(data_root, scene_id))
        T = np.load(trajectory_path(data_root, scene_id))[pid]
        sample = read_sample(data_root, scene_id, pid, 1, with_normals=False, with_poses=False)
        h, w = sample.depth_m.shape
        K = D435.scaled_K(w, h)
        renderer.mitsuba_scene(scene)  # loaded before the clock: every variant renders a loaded scene
        for name, options in variants.items():
            t0 = time.perf_counter()
            rgb = renderer.render_rgb(scene, T, K, (w, h), seed=seed + options.get("seed", 0),
                                      grid=options.get("grid"))
            secs[name].append(time.perf_counter() - t0)
            rmse[name].append(glass_rmse(completer.complete(rgb, sample.depth_m, K), sample.depth_gt_m, sample.mask))
    keep = [i for i, r in enumerate(rmse["full"]) if r is not None]
    base = np.array([rmse["full"][i] for i in keep])
    out = {}
    for name in variants:
        r = np.array([rmse[name][i] for i in keep])
        out[name] = {"render_s_median": round(statistics.median(secs[name]), 3),
                     "glass_rmse_m": round(float(r.mean()), 4),
                     "mean_abs_diff_to_full_m": round(float(np.abs(r - base).mean()), 4)}
    return {"views": len(keep), "quality": quality, "variants": out}


def _views(data_root: Path, n: int):
    """(scene_id, perspective_id) of the dataset's first ``n`` D435 samples with an RGB image."""
    found = []
    scene_dirs = [p for p in Path(data_root).glob("scene*") if p.is_dir() and p.name[5:].isdigit()]
    for scene_dir in sorted(scene_dirs, key=lambda p: int(p.name[5:])):
        for persp in sorted((d for d in scene_dir.iterdir() if d.is_dir() and d.name.isdigit()), key=lambda p: int(p.name)):
            if (persp / "rgb1.png").exists():
                found.append((int(scene_dir.name[5:]), int(persp.name)))
            if len(found) == n:
                return found
    if not found:
        raise FileNotFoundError(f"{data_root} holds no generated samples (scene*/N/rgb1.png)")
    return found


@cli_errors
def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", type=Path, required=True, help="a dataset written by scripts/generate_dataset.py")
    p.add_argument("--views", type=positive_int, default=16)
    p.add_argument("--quality", default="preview", choices=("preview", "default"))
    p.add_argument("--weights", help="DFNet weights (default: the shipped ones)")
    args = p.parse_args(argv)
    result = compare(args.data_root, args.views, args.quality, args.weights)
    print(f"{result['views']} views, quality {result['quality']}")
    print(f"{'variant':<18} {'render s':>9} {'glass RMSE m':>13} {'|diff| to full m':>17}")
    for name, v in result["variants"].items():
        print(f"{name:<18} {v['render_s_median']:>9.3f} {v['glass_rmse_m']:>13.4f} {v['mean_abs_diff_to_full_m']:>17.4f}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
