"""A simulated RGB-D ``Camera`` that renders the current physics state with Mitsuba.

The camera keeps the :class:`sim.scene.Scene` the robot world was built from and, on every
``capture``, moves each placed object to its current physics pose (world keys = the scene's
instance numbers, see :func:`world_objects_from_scene`), then has a :class:`sim.capture.SceneCapture`
render it: RGB, the raw depth of its sensor model (D435, L515 or ideal) and the ground truth, the
same camera the dataset generator uses. The robot itself is not rendered (the renderer draws
scene objects only). The camera is fixed (``T_world_cam``) or wrist-mounted (``T_tcp_cam``,
following the TCP).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from grasping.device_protocols import Frame
from sim.sim_devices import make_sim_rig
from sim.physics.robot_config import RobotWorldConfig


def world_objects_from_scene(scene, lookup=None) -> list:
    """``(instance, spec, T_world_obj)`` for each placed object, for ``make_sim_rig``.

    ``lookup`` maps an ``object_id`` to its spec (default ``sim.objects.get_object``). The robot
    world keys objects by instance number, so ``held_object()`` returns an instance.
    """
    if lookup is None:
        from sim.objects import get_object as lookup
    return [(o.instance, lookup(o.object_id), np.asarray(o.T_world_obj)) for o in scene.objects]


class SimCamera:
    """``Camera`` over a robot world and the scene it came from.

    Args:
        world: the robot world (``object_pose``, ``T_world_tcp``, ``time_s``).
        scene: the :class:`sim.scene.Scene` whose objects the world simulates.
        capture: a :class:`sim.capture.SceneCapture` (sensor, quality, image size, intrinsics);
            ``None`` gives a camera that only reports its pose (``capture`` raises).
        T_world_cam: fixed 4x4 camera pose (OpenCV axes), or ``None`` with ``T_tcp_cam``.
        T_tcp_cam: wrist mounting, 4x4 camera pose in the TCP frame.
        seed: base seed; capture ``n`` uses ``seed + n`` (same seed -> same frames).
        with_ground_truth: add ``depth_gt``, ``mask``, ``instance``, ``normals_cam``, ``poses_cam``
            to extras.
        with_rgb: render the RGB; ``False`` gives a black image of the right size (for depth
            sources that never look at it: the render is most of a capture's cost).
    """

    def __init__(self, world, scene, capture, T_world_cam=None, T_tcp_cam=None, seed: int = 0,
                 with_ground_truth: bool = True, with_rgb: bool = True):
        if (T_world_cam is None) == (T_tcp_cam is None):
            raise ValueError("give exactly one of T_world_cam (fixed) or T_tcp_cam (wrist)")
        self._world, self._scene, self._capture = world, scene, capture
        self._fixed = None if T_world_cam is None else np.asarray(T_world_cam, dtype=np.float64)
        self._mount = None if T_tcp_cam is None else np.asarray(T_tcp_cam, dtype=np.float64)
        self._seed, self._count = int(seed), 0
        self._gt, self._rgb = with_ground_truth, with_rgb

    def T_world_cam(self) -> np.ndarray:
        """The camera pose now (fixed, or the TCP pose times the wrist mounting)."""
        if self._fixed is not None:
            return self._fixed.copy()
        return self._world.T_world_tcp() @ self._mount

    def current_scene(self):
        """The scene with every object at its current physics pose."""
        placed = tuple(dataclasses.replace(o, T_world_obj=self._world.object_pose(o.instance))
                       for o in self._scene.objects)
        return dataclasses.replace(self._scene, objects=placed)

    def capture(self) -> Frame:
        """A frame of the current physics state (RGB, raw depth, intrinsics, pose, ground truth)."""
        if self._capture is None:
            raise RuntimeError("this SimCamera has no SceneCapture: it only reports its pose")
        seed = self._seed + self._count
        self._count += 1
        view = self._capture.capture(self.current_scene(), self.T_world_cam(), seed, rgb=self._rgb,
                                     ground_truth=self._gt)
        if view.rgb is None:
            view = dataclasses.replace(view, rgb=np.zeros((*view.depth_m.shape, 3), np.uint8))
        return view.frame(self._world.time_s)


def make_scene_rig(scene, config=None, capture=None, T_world_cam=None, T_tcp_cam=None, seed: int = 0,
                   lookup=None):
    """A simulated ``Rig`` for a :class:`sim.scene.Scene`: robot world + posed ``SimCamera``.

    The world's table takes the scene's table size (centred at the origin); objects are keyed
    by instance number. Without ``capture`` (a :class:`sim.capture.SceneCapture`) the rig has no
    camera (``capture`` raises).

    Returns:
        ``(rig, world)``.
    """
    config = config or RobotWorldConfig()
    config = dataclasses.replace(config, table_size_xy=tuple(scene.table.size_xy),
                                 table_center_xy=(0.0, 0.0))
    camera = None
    if capture is not None:

        def camera(world):
            return SimCamera(world, scene, capture, T_world_cam, T_tcp_cam, seed)

    return make_sim_rig(config, world_objects_from_scene(scene, lookup), camera=camera)
