"""Rewrite the poses of a dataset generated before ``pose/`` had one frame.

Before, each camera's sample wrote its own ``T_cam_obj`` into the viewpoint's one ``pose/``
folder, so the files held the L515's poses after an uninterrupted run and the D435's wherever a
resumed run had redone the D435 only. The simulator's scene (``scene{N}/scene.json``) and the
D435's trajectory (``scene{N}/trajectory.npy``) are kept beside the images, so the D435's poses
are computed again exactly as the generator now writes them (the same bytes as a fresh run); the
images do not change. ``python -m sim.generate.migrate ROOT`` (docs/dataset.md#object-poses).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sim.generate.runner import MANIFEST, POSE_FRAME
from sim.generate.worker import camera_to_camera, object_poses, scene_json_path, trajectory_path
from sim.scene import Scene
from transcg.cli import cli_errors
from transcg.io import atomic_save_npy, atomic_write_json
from transcg.layout import POSE_CAMERA, sample_dir, write_camera_transform
from transcg.verify import check_pose_frames


def _scene_ids(root: Path) -> list[int]:
    return sorted(int(p.name[5:]) for p in root.glob("scene*") if p.name[5:].isdigit())


def _rewrite_scene(root: Path, scene_id: int) -> int:
    """Rewrite ``pose/`` of every viewpoint of one scene that has images; returns the files written."""
    if not (scene_json_path(root, scene_id).exists() and trajectory_path(root, scene_id).exists()):
        raise FileNotFoundError(f"{root}/scene{scene_id} lacks scene.json or trajectory.npy: its poses cannot "
                                "be recomputed (a dataset not written by the generator?)")
    scene = Scene.from_json(scene_json_path(root, scene_id))
    trajectory = np.load(trajectory_path(root, scene_id), allow_pickle=False)
    written = 0
    for pid, T_world_d435 in enumerate(trajectory):
        folder = sample_dir(root, scene_id, pid)
        if not folder.is_dir():
            continue  # not rendered yet: the resumed run writes it
        poses = object_poses(scene, T_world_d435)
        for stale in (folder / "pose").glob("*.npy"):
            if int(stale.stem) not in poses:
                stale.unlink()
        for object_id, T in poses.items():
            atomic_save_npy(folder / "pose" / f"{object_id}.npy", T)
            written += 1
    return written


def migrate_poses(root) -> dict:
    """Rewrite every ``pose/`` of a generated dataset in the D435's frame, write
    ``T_camera2_camera1.npy`` and mark ``generation.json``; running it again changes nothing.

    Returns:
        ``{"scenes": n, "pose_files": n written, "check": {camera: fraction of mesh vertices on
        the masks}}``; the check is :func:`transcg.verify.check_pose_frames` after the rewrite.

    Raises:
        FileNotFoundError: ``root`` is not a generated dataset, or a scene lacks its scene.json
            or trajectory.
        ValueError: the poses still miss the masks after the rewrite.
    """
    root = Path(root)
    manifest = root / MANIFEST
    if not manifest.exists():
        raise FileNotFoundError(f"{root} holds no generated dataset ({MANIFEST} missing)")
    scenes = _scene_ids(root)
    files = sum(_rewrite_scene(root, s) for s in scenes)
    write_camera_transform(root, camera_to_camera())
    report = check_pose_frames(root) if (root / "models" / "objects.json").exists() else None
    if report is not None and not report.ok:
        raise ValueError(f"{root}: after rewriting the poses: {'; '.join(report.problems)}")
    # last: a migration killed before this point is simply run again
    atomic_write_json(manifest, {**json.loads(manifest.read_text()), **POSE_FRAME})
    return {"scenes": len(scenes), "pose_files": files, "pose_camera": POSE_CAMERA,
            "check": None if report is None else {c: round(f, 4) for c, f in report.agreement.items()}}


@cli_errors
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sim.generate.migrate", description=__doc__.split("\n")[0])
    parser.add_argument("root", type=Path, help="the dataset folder (the --out of generate_dataset.py)")
    args = parser.parse_args(argv)
    print(json.dumps(migrate_poses(args.root)))


if __name__ == "__main__":
    main()
