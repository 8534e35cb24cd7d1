"""Simulated views for grasp-detector training and AP evaluation: scenes to (meshes, poses), views
to (depth, instance ids, workspace mask).

``scripts/train_grasp.py`` and ``scripts/eval_grasp.py`` are front ends over this. It joins the
simulator to ``grasping``, so it lives in ``sim`` (``grasping`` never imports ``sim``). The views are
made by :class:`sim.capture.SceneCapture` (the dataset generator's sensors), and the depth the
detector sees is one of the trials' depth sources (``grasping.pipeline.DEPTH_SOURCES``:
raw, dfnet, gt, inpaint) of one sensor (``sim.capture.SENSORS``: d435, l515, ideal).
"""

from __future__ import annotations

import numpy as np

from grasping.depth_sources import spec_uses_rgb
from grasping.pipeline import DEPTH_SOURCES, make_depth_source
from grasping.pointcloud import world_box_mask
from sim.capture import SENSORS, CaptureConfig, SceneCapture


def scene_objects(scene):
    """[(instance, mesh, T_world_obj)] of a ``sim.scene.Scene`` (instances are unique per scene)."""
    from sim.objects import get_object

    return [(o.instance, get_object(o.object_id).mesh(), np.asarray(o.T_world_obj)) for o in scene.objects]


class ViewSource:
    """Renders the depth a grasp detector sees, and the instances, of simulated views.

    Args:
        depth: one of ``grasping.pipeline.DEPTH_SOURCES``: ``raw`` (the sensor's depth), ``dfnet``
            (raw completed by DFNet; needs its weights), ``gt`` (the exact depth), ``inpaint``
            (raw with its holes inpainted).
        sensor: one of ``sim.capture.SENSORS`` (the raw depth's sensor; ``gt`` needs none).
        size: (width, height) of the views; quality: the RGB's render preset (only ``dfnet``
            looks at the RGB).
        dfnet_weights: DFNet ``.safetensors`` for ``dfnet`` (``None``: the packaged weights).
    """

    def __init__(self, depth: str = "gt", sensor: str = "d435", size=(640, 360), quality: str = "preview",
                 dfnet_weights=None):
        if depth not in DEPTH_SOURCES:
            raise ValueError(f"depth must be one of {DEPTH_SOURCES}, got {depth!r}")
        if sensor not in SENSORS:
            raise ValueError(f"sensor must be one of {SENSORS}, got {sensor!r}")
        self.depth, self.sensor, self.size = depth, sensor, (int(size[0]), int(size[1]))
        # the exact depth needs no sensor model: skip its cost
        self.camera = SceneCapture(CaptureConfig(sensor="ideal" if depth == "gt" else sensor, quality=quality,
                                                 image_size=self.size))
        self.K = self.camera.K
        self._depth_of = make_depth_source(depth, dfnet_weights)

    def render(self, scene, T_world_cam, seed: int = 0):
        """(depth_m H×W float32, instance ids H×W int32, workspace mask H×W bool) for one view.

        ``seed`` (non-negative) seeds the sensor and the RGB (``sim.capture``'s seed policy).
        """
        view = self.camera.capture(scene, T_world_cam, seed, rgb=spec_uses_rgb(self.depth))
        depth = np.asarray(self._depth_of(view.frame()), dtype=np.float32)
        half = np.asarray(scene.table.size_xy) / 2
        mask = world_box_mask(depth, self.K, T_world_cam, (-half[0], -half[1], -0.01), (half[0], half[1], 0.4))
        return depth, view.ground_truth.instance, mask


def camera_poses(scene, count: int, seed: int):
    """``count`` viewpoints of the scene's trajectory, spread evenly with a seeded offset."""
    poses = scene.viewpoints()
    start = int(np.random.default_rng(seed).integers(len(poses)))
    step = max(1, len(poses) // count)
    return [poses[(start + i * step) % len(poses)] for i in range(count)]
