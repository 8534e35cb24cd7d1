"""Running the generator: local worker processes or a Ray cluster, resumable, deterministic.

Stages: (1) build and settle every scene (``scene{N}/scene.json`` + trajectory), (2) render every
work item, (3) verify frames (blur, exposure) and write the scene and root metadata, (4) export the
object models to ``models/``. Each stage skips what is already on disk, so an interrupted run,
rerun with the same arguments, finishes without redoing or corrupting finished samples. The bytes
written do not depend on the number of workers: every seed derives from (seed, scene, viewpoint,
camera), never from the order in which work is done.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections import defaultdict
from pathlib import Path

from tqdm import tqdm

from sim.generate.plan import plan_scenes, plan_work
from sim.generate.presets import GeneratorConfig
from sim.generate.worker import ViewpointWorker, build_scene, camera_to_camera, sample_complete, scene_json_path
from sim.scene import Scene
from transcg.layout import read_sample, sample_dir
from transcg.layout_writer import DatasetWriter
from transcg.geometry import CAMERAS
from transcg.io import atomic_write_json
from transcg.verify import VerifyConfig, check_frame

MANIFEST = "generation.json"
#: The manifest's record of how ``pose/`` was written: once per viewpoint, in the D435's frame
#: (docs/dataset.md#object-poses). A manifest without it is from the old rule, under which each
#: camera wrote its own poses into the one folder and the last one written won.
POSE_FRAME = {"pose_frame": "D435"}


class ManifestMismatchError(RuntimeError):
    """The output folder holds a dataset generated with other settings."""


class OldPoseFrameError(ManifestMismatchError, ValueError):
    """The output folder holds a dataset whose poses were written under the old rule (a ValueError
    too, so that the scripts report it, with the migration command, in one line)."""


def _stored_config(values) -> GeneratorConfig | None:
    """A manifest's configuration, fields added since it was written at their defaults (their
    defaults are what it was generated with); None if it is not a configuration."""
    if not isinstance(values, dict):
        return None
    try:
        return GeneratorConfig.from_dict(values)
    except (TypeError, ValueError):
        return None


def check_manifest(root: Path, config: GeneratorConfig) -> None:
    """Write the manifest on the first run; on a rerun, refuse a different configuration."""
    path = root / MANIFEST
    wanted = {"generator": "transcg-sim", "config": config.to_dict(), **POSE_FRAME}
    if path.exists():
        found = json.loads(path.read_text())
        if _stored_config(found.get("config")) != config:
            raise ManifestMismatchError(
                f"{root} was generated with {found.get('config')}, not {wanted['config']}; "
                "use another --out or the same arguments to resume")
        if found.get("pose_frame") != POSE_FRAME["pose_frame"]:
            # resuming would mix the old files with new ones; the migration rewrites them all
            raise OldPoseFrameError(
                f"{root} was generated before pose/ had one frame (each camera overwrote the other's "
                f"poses); run `python -m sim.generate.migrate {root}` first (docs/dataset.md#object-poses)")
        return
    atomic_write_json(path, wanted)


# --- local worker processes ---------------------------------------------------------------------
_worker: ViewpointWorker | None = None


def _init_worker(root: str, config: GeneratorConfig, threads: int = 1) -> None:
    global _worker
    import drjit as dr
    import torch

    # The pool already fills the cores; more threads per process only contend with each other.
    torch.set_num_threads(threads)
    dr.set_thread_count(threads)
    _worker = ViewpointWorker(root, config)


def _run_item(item):
    return _worker.run(item)


def _build_scene_task(args):
    root, plan, config = args
    return build_scene(Path(root), plan, config)


def _pool_map(fn, items, workers: int, initializer=None, initargs=()):
    """Yield ``fn(item)`` for every item, in a spawn pool when ``workers > 1`` (Mitsuba is not fork-safe)."""
    if workers <= 1:
        if initializer:
            initializer(*initargs)
        yield from map(fn, items)
        return
    with mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs) as pool:
        yield from pool.imap_unordered(fn, items)


def _threads_per_worker(workers: int) -> int:
    """Cores per local worker process (at least one)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


# --- Ray ----------------------------------------------------------------------------------------
def _ray_map(address: str, root: str, config: GeneratorConfig, items, workers: int):
    """Yield work-item results from a pool of Ray actors (``root`` must be on a shared filesystem)."""
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise ImportError("--ray needs Ray: pip install '.[ray]'") from None
    ray.init(address=address, ignore_reinit_error=True)
    actor = ray.remote(num_cpus=1)(ViewpointWorker)
    n = workers if workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
    pool = ActorPool([actor.remote(root, config) for _ in range(n)])
    yield from pool.map_unordered(lambda a, item: a.run.remote(item), items)


# --- the whole run ------------------------------------------------------------------------------
def _add(total: dict, timings: dict) -> None:
    for k, v in timings.items():
        total[k] += v


#: The frame check of rendered frames: exposure as the paper's; blur only for a frame with almost no
#: detail (a failed render). A render has no motion blur, so a low Laplacian variance means a scene
#: with little texture: the paper's threshold for a real camera's frames (30) dropped 150 of 864
#: denoised renders of sim-s48 and the standing data (the lowest at 7.1, the median 77), whole
#: low-texture scenes among them (docs/dataset.md#frame-checks).
RENDER_VERIFY = VerifyConfig(min_laplacian_var=1.0)


def verify_scene(root: Path, scene_id: int, perspectives: int, verify: VerifyConfig) -> dict[int, list[int]]:
    """Valid perspectives per camera: written completely and passing the blur and exposure checks."""
    valid = {}
    for camera in CAMERAS:
        valid[camera] = [pid for pid in range(perspectives) if sample_complete(root, scene_id, pid, camera)
                         and check_frame(read_sample(root, scene_id, pid, camera, False, False).rgb, verify).valid]
    return valid


def generate(root, config: GeneratorConfig, workers: int = 2, ray_address: str | None = None,
             verify: VerifyConfig = RENDER_VERIFY, progress: bool = True) -> dict:
    """Generate (or finish) a simulated TransCG dataset in ``root``.

    Args:
        workers: local worker processes (>= 1; 1 = serial), or Ray actors with ``ray_address``
            (0 there = one per CPU of the cluster).

    Returns:
        ``{"samples": written now, "samples_total": in the dataset, "s_per_sample": wall seconds per
        sample written now, "stages": {stage: seconds summed over workers}, "wall_s": ...}``.
    """
    lowest = 0 if ray_address else 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < lowest:
        raise ValueError(f"workers must be an int >= {lowest}"
                         f"{' (0 = one per cluster CPU)' if ray_address else ''}, got {workers!r}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    check_manifest(root, config)
    t_start = time.perf_counter()
    stages = defaultdict(float)
    scenes = plan_scenes(config)
    todo = [s for s in scenes if not scene_json_path(root, s.scene_id).exists()]
    args = [(str(root), s, config) for s in todo]
    for timings in tqdm(_pool_map(_build_scene_task, args, min(workers, len(args)) if args else 1),
                        total=len(args), desc="scenes", disable=not progress or not args):
        _add(stages, timings)
    items = [it for it in plan_work(config)
             if not all(sample_complete(root, it.scene_id, p, c) for p in it.perspective_ids for c in CAMERAS)]
    n_local = min(workers, len(items)) if items else 1
    results = (_ray_map(ray_address, str(root), config, items, workers) if ray_address else
               _pool_map(_run_item, items, n_local, _init_worker, (str(root), config, _threads_per_worker(n_local))))
    written = 0
    with tqdm(total=sum(len(it.perspective_ids) for it in items) * len(CAMERAS), desc="samples", unit="sample",
              disable=not progress or not items) as bar:
        for result in results:
            written += result["samples"]
            _add(stages, result["timings"])
            bar.update(result["samples"])
    t0 = time.perf_counter()
    meta = write_metadata(root, config, scenes, verify)
    stages["verify_metadata"] += time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    return {"samples": written, "samples_total": meta["train_samples"] + meta["test_samples"],
            "s_per_sample": wall / written if written else 0.0, "wall_s": wall,
            "stages": {k: round(v, 3) for k, v in sorted(stages.items())}}


def index_complete_scenes(root, config: GeneratorConfig, verify: VerifyConfig = RENDER_VERIFY) -> dict:
    """Write the dataset metadata for the scenes finished so far, so that a dataset still being
    generated can already be read (for example to start training); returns the root metadata.

    Only the unbroken run of finished scenes 1…K is indexed (the layout numbers scenes without
    gaps). Finishing the generation later rewrites the metadata for every scene.

    Raises:
        ManifestMismatchError: ``root`` was generated with another configuration.
        FileNotFoundError: not even scene 1 is finished.
    """
    root = Path(root)
    if not (root / MANIFEST).exists():
        raise FileNotFoundError(f"{root} holds no generated dataset ({MANIFEST} missing)")
    check_manifest(root, config)
    finished = []
    for plan in plan_scenes(config):
        done = scene_json_path(root, plan.scene_id).exists() and all(
            sample_complete(root, plan.scene_id, p, c) for p in range(config.perspectives) for c in CAMERAS)
        if not done:
            break
        finished.append(plan)
    if not finished:
        raise FileNotFoundError(f"{root}: scene 1 is not finished yet; nothing to index")
    return write_metadata(root, config, finished, verify)


def write_metadata(root: Path, config: GeneratorConfig, scenes, verify: VerifyConfig) -> dict:
    """Scene metadata (valid perspectives after verification), models/ and the root metadata."""
    from sim.objects.io import export_library

    writer = DatasetWriter(root, image_size=config.image_size, T_camera2_camera1=camera_to_camera())
    for plan in scenes:
        scene = Scene.from_json(scene_json_path(root, plan.scene_id))
        model_list = sorted({int(o.object_id) for o in scene.objects})
        valid = verify_scene(root, plan.scene_id, config.perspectives, verify)
        writer.write_scene_metadata(plan.scene_id, plan.scene_type, plan.split, model_list, valid)
    if not (root / "models" / "objects.json").exists():
        export_library(root / "models")
    return writer.finalize(perspective_num=config.perspectives)


def sample_paths(root: Path, scene_id: int, perspective_id: int):
    """All files of one viewpoint (for tests and tools that compare runs)."""
    return sorted(p for p in sample_dir(root, scene_id, perspective_id).rglob("*") if p.is_file())
