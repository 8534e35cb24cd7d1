"""Rendering one work item: a chunk of viewpoints of one scene, both cameras.

A worker process keeps one :class:`ViewpointWorker` (renderer and sensor models built once) and
reuses the loaded Mitsuba scene while consecutive items belong to the same scene. A sample is
complete when its ``rgb{c}.png`` exists (the writer writes it last), so a rerun skips it.
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from sim.capture import SceneCapture
from sim.generate.plan import ScenePlan, WorkItem, derive_seed
from sim.generate.presets import GeneratorConfig
from sim.render import RenderConfig, Renderer
from sim.scene import Scene, make_scene, viewpoint_trajectory
from sim.sensors import labels_from_references
from transcg.layout import POSE_CAMERA, sample_dir
from transcg.layout_writer import DatasetWriter
from transcg.geometry import CAMERAS, invert_pose, make_pose
from transcg.io import atomic_save_npy

#: The L515 sits beside the D435 on the wrist mount: its optical centre in the D435 frame, metres.
L515_OFFSET_M = (0.07, 0.0, 0.0)


def camera_to_camera() -> np.ndarray:
    """The rig's ``T_camera2_camera1`` (= ``T_l515_d435``): D435-frame points to the L515's frame,
    written beside the dataset as the released TransCG does (docs/dataset.md#object-poses)."""
    return invert_pose(make_pose(np.eye(3), np.array(L515_OFFSET_M)))


def object_poses(scene: Scene, T_world_cam: np.ndarray) -> dict:
    """``{object_id: T_cam_obj}`` of every placed object seen from ``T_world_cam`` (4×4, metres):
    the ``pose/`` files, computed as the ground truth computes them (``sim.render.ground_truth``)."""
    T_cam_world = invert_pose(np.asarray(T_world_cam, dtype=np.float64))
    return {int(o.object_id): T_cam_world @ o.T_world_obj for o in scene.objects}


def scene_json_path(root: Path, scene_id: int) -> Path:
    """Where the simulator's scene description is kept: ``scene{N}/scene.json``."""
    return Path(root) / f"scene{scene_id}" / "scene.json"


def trajectory_path(root: Path, scene_id: int) -> Path:
    """The scene's D435 camera poses ``T_world_cam``, (P, 4, 4) float64: ``scene{N}/trajectory.npy``."""
    return Path(root) / f"scene{scene_id}" / "trajectory.npy"


def camera_pose(T_world_d435: np.ndarray, camera: int) -> np.ndarray:
    """The pose of camera ``camera`` (1 D435, 2 L515) on the rig whose D435 is at ``T_world_d435``."""
    if camera == 1:
        return T_world_d435
    return T_world_d435 @ make_pose(np.eye(3), np.array(L515_OFFSET_M))


def sample_complete(root: Path, scene_id: int, perspective_id: int, camera: int) -> bool:
    """Whether a sample was written completely (its RGB image, written last, exists)."""
    return (sample_dir(root, scene_id, perspective_id) / f"rgb{camera}.png").exists()


def build_scene(root: Path, plan: ScenePlan, config: GeneratorConfig) -> dict:
    """Build, settle and save one scene and its trajectory unless already saved; returns timings."""
    if scene_json_path(root, plan.scene_id).exists() and trajectory_path(root, plan.scene_id).exists():
        return {}
    t0 = time.perf_counter()
    scene = make_scene(plan.seed, scene_type=plan.scene_type, split=plan.split)
    poses = viewpoint_trajectory(config.perspectives, radius_m=config.radius_m, elevation_deg=config.elevation_deg,
                                 rings=min(4, config.perspectives),
                                 seed=derive_seed(plan.seed, 2) % (1 << 31))
    atomic_save_npy(trajectory_path(root, plan.scene_id), np.stack(poses))
    scene.to_json(scene_json_path(root, plan.scene_id))  # last: the scene is done once this exists
    return {"scene_build": time.perf_counter() - t0}


class ViewpointWorker:
    """Renders viewpoints of a dataset under construction; one per worker process.

    Both cameras are :class:`sim.capture.SceneCapture` s configured by
    :meth:`GeneratorConfig.capture_config`; they share one renderer, which keeps the current scene
    loaded (lit and unlit) while consecutive viewpoints belong to it.
    """

    def __init__(self, root, config: GeneratorConfig):
        self.root = Path(root)
        self.config = config
        self.writer = DatasetWriter(self.root, image_size=config.image_size, T_camera2_camera1=camera_to_camera())
        renderer = Renderer(RenderConfig(quality=config.quality))
        self.cameras = {c: SceneCapture(config.capture_config(CAMERAS[c].name.lower()), renderer) for c in CAMERAS}
        self._scene_id, self._scene, self._trajectory = None, None, None

    def _load(self, scene_id: int) -> None:
        if scene_id == self._scene_id:
            return
        self._scene = Scene.from_json(scene_json_path(self.root, scene_id))
        self._trajectory = np.load(trajectory_path(self.root, scene_id), allow_pickle=False)
        self._scene_id = scene_id

    def run(self, item: WorkItem) -> dict:
        """Render every missing sample of ``item``; returns seconds per stage and the sample count."""
        timings = defaultdict(float)
        t0 = time.perf_counter()
        self._load(item.scene_id)
        timings["scene_load"] += time.perf_counter() - t0
        samples = 0
        for pid in item.perspective_ids:
            for camera in CAMERAS:
                if sample_complete(self.root, item.scene_id, pid, camera):
                    continue
                self._render_sample(item.scene_id, pid, camera, timings)
                samples += 1
        return {"samples": samples, "timings": dict(timings)}

    def _render_sample(self, scene_id: int, pid: int, camera: int, timings: dict) -> None:
        name = CAMERAS[camera].name
        T_world_cam = camera_pose(self._trajectory[pid], camera)
        seed = derive_seed(self.config.seed, 3, scene_id, pid, camera)
        view = self.cameras[camera].capture(self._scene, T_world_cam, seed)
        for stage, seconds in view.timings_s.items():
            timings[f"sensor_{name}" if stage == "sensor" else stage] += seconds
        gt = view.ground_truth
        t0 = time.perf_counter()
        labels = labels_from_references(view.depth_m, view.references, gt.depth_m)
        timings["failure_labels"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        # pose/ is the D435's, whichever camera this is and whichever was rendered last (a resumed
        # run may redo one camera only): the L515's poses are derived from it on read
        poses = object_poses(self._scene, T_world_cam) if camera == POSE_CAMERA else {}
        self.writer.write_sample(scene_id, pid, camera, view.rgb, view.depth_m, gt.depth_m, gt.mask,
                                 gt.normals_cam, poses, extra_png={f"depth{camera}-fail": labels})
        timings["write"] += time.perf_counter() - t0
