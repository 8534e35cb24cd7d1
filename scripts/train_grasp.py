"""Train the GraspNet-baseline-style detector on simulated scenes (resumable).

Two steps, both resumable (finished files are skipped / training continues from its checkpoint):

  # 1. build the training cache: scene labels + view samples from simulated scenes
  python scripts/train_grasp.py data --data runs/grasp_data --scenes 40 --views 6
  # 2. train (CPU-sized network by default), logs to OUT/log.csv, weights OUT/model.safetensors
  python scripts/train_grasp.py train --data runs/grasp_data --out runs/grasp_cpu --steps 6000

Depth for the clouds: ground truth by default, or one of the trials' depth sources
``--depth raw|inpaint|dfnet`` of a simulated sensor ``--camera d435|l515`` (the dataset generator's).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from grasping.pipeline import DEPTH_SOURCES
from sim.capture import SENSORS
from sim.grasp_views import ViewSource, camera_poses, scene_objects
from transcg.cli import cli_errors


def make_data(args) -> None:
    """Render scenes and write ``scenes/<name>.npz`` and ``views/<name>__<k>.npz`` (skipping done ones)."""
    import torch
    from tqdm import tqdm

    from grasping.label_cache import SceneLabelSet, build_scene_labels, make_view_sample, save_view_sample
    from grasping.labels import LabelConfig
    from grasping.pointcloud import CloudConfig
    from sim.scene import make_scene

    torch.set_num_threads(args.threads)
    root = Path(args.data)
    source = ViewSource(args.depth, args.camera, size=args.size, dfnet_weights=args.dfnet_weights)
    label_config = LabelConfig(max_points=args.label_points)
    cloud = CloudConfig(num_points=args.num_points)
    types = args.scene_types.split(",")
    for i in tqdm(range(args.scenes), desc="scenes", unit="scene"):
        seed = args.first_seed + i
        name = f"{args.split}{seed:05d}"
        views = [root / "views" / f"{name}__{k}.npz" for k in range(args.views)]
        if all(v.is_file() for v in views):
            continue
        t0 = time.perf_counter()
        scene = make_scene(seed, types[i % len(types)], args.split)
        scene_path = root / "scenes" / f"{name}.npz"
        if scene_path.is_file():
            labels = SceneLabelSet.load(scene_path)
        else:
            labels = build_scene_labels(scene_objects(scene), root / "object_labels", label_config)
            labels.save(scene_path)
        t1 = time.perf_counter()
        for k, (view, T_world_cam) in enumerate(zip(views, camera_poses(scene, args.views, seed))):
            if view.is_file():
                continue
            depth, instance, mask = source.render(scene, T_world_cam, seed=seed * 1000 + k)
            sample = make_view_sample(labels, depth, source.K, instance, T_world_cam, cloud, seed=seed * 1000 + k,
                                      workspace_mask=mask)
            save_view_sample(sample, view)
        tqdm.write(f"{name}: {len(labels.object_ids)} objects, labels {t1 - t0:.1f} s, views {time.perf_counter() - t1:.1f} s")


def run_training(args) -> None:
    import torch

    from grasping.detector import DetectorConfig
    from grasping.train import DetectorTrainConfig, train_detector

    torch.set_num_threads(args.threads)
    net = DetectorConfig() if args.net == "full" else DetectorConfig.cpu()
    config = DetectorTrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                         checkpoint_every=args.checkpoint_every, device=args.device)
    detector = train_detector(args.data, args.out, net, config)
    print(f"weights: {Path(args.out) / 'model.safetensors'} ({sum(p.numel() for p in detector.model.parameters())} parameters)")


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("data", help="build the training cache from simulated scenes")
    d.add_argument("--data", required=True, help="cache folder")
    d.add_argument("--scenes", type=int, default=40)
    d.add_argument("--views", type=int, default=6, help="views per scene")
    d.add_argument("--first-seed", type=int, default=0)
    d.add_argument("--split", default="train", choices=("train", "test"))
    d.add_argument("--scene-types", default="isolated,cluttered")
    d.add_argument("--depth", default="gt", choices=DEPTH_SOURCES,
                   help="gt (exact depth), raw (the --camera sensor's), inpaint (raw, holes inpainted), dfnet "
                   "(raw completed by DFNet)")
    d.add_argument("--camera", default="d435", choices=SENSORS, help="the sensor of raw depth")
    d.add_argument("--dfnet-weights", default=None, help="DFNet .safetensors for --depth dfnet")
    d.add_argument("--size", type=int, nargs=2, default=(640, 360), metavar=("W", "H"))
    d.add_argument("--num-points", type=int, default=20000)
    d.add_argument("--label-points", type=int, default=128, help="max label points per object")
    d.add_argument("--threads", type=int, default=1)
    t = sub.add_parser("train", help="train or resume")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--net", default="cpu", choices=("cpu", "full"),
                   help="cpu: half the seeds/samples of GraspNet-baseline (trains in hours here); full: the baseline")
    t.add_argument("--steps", type=int, default=6000)
    t.add_argument("--batch-size", type=int, default=2)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--checkpoint-every", type=int, default=100)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--device", default="cpu", help="torch device: cpu (tested) or cuda (untested here, no GPU)")
    args = p.parse_args(argv)
    make_data(args) if args.command == "data" else run_training(args)


if __name__ == "__main__":
    main()
