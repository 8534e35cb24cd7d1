"""A trials run as one Rerun recording: each attempt a step on the ``attempt`` timeline.

:class:`TrialRecorder` observes :func:`grasping.trials.run_experiment` (its ``on_plan`` and
``on_attempt`` hooks) and the simulated arm (``SimBackend.arm_observer``): before the grasp is
executed it logs the frame (RGB, raw / planner / ground-truth depth under the camera's pinhole,
the transparent mask and the failure labels), the objects, the planner's cloud, the top-k
candidates and the chosen grasp; during the motion the arm's link frames every
``motion_period_s`` of simulated time on the ``motion_s`` timeline; after it, the outcome and the
contacts. The entity layout is in ``envs/rerun_log.py`` (docs/visual_logs.md).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from envs import rerun_log as rl
from grasping.device_protocols import Frame
from grasping.grasp_group import Grasp


@runtime_checkable
class SceneBackend(Protocol):
    """What a backend offers to draw its objects (the simulated one does; the real one does not)."""

    def object_poses(self) -> dict[int, np.ndarray]: ...

    def lookup(self, object_id): ...


def failure_labels_of(frame: Frame) -> np.ndarray | None:
    """H×W uint8 ``FailureCode`` of the frame's raw depth against its ground truth, or ``None``
    without ground truth. The trials render no sensor references (they cost a trace), so glass
    seen through or reflected is labelled ``OTHER_ERROR`` here, unlike the dataset's
    ``depth{c}-fail.png``."""
    from sim.sensors.failure import failure_labels

    gt = frame.extras.get("depth_gt")
    return None if gt is None else failure_labels(frame.depth_m, gt)


class TrialRecorder:
    """Logs one trials run (one depth source) under ``root`` of an open :class:`envs.rerun_log.Recording`.

    Args:
        rec: the recording (shared by every depth source of a run: one root each).
        root: entity path of this run (e.g. ``inpaint``).
        backend: the trials backend (its scene, objects and arm are drawn when it has them).
        pipeline: the policy; its ``last`` dict (planner depth, cloud, candidates) is drawn when present.
        top_k: candidate grasps drawn per attempt.
        motion_period_s: simulated seconds between two logged arm poses.
    """

    def __init__(self, rec: rl.Recording, root: str, backend, pipeline=None, top_k: int = 10,
                 motion_period_s: float = 0.05):
        if top_k < 0 or not motion_period_s > 0:
            raise ValueError(f"top_k must be >= 0 and motion_period_s > 0, got {top_k}, {motion_period_s}")
        self.rec, self.root, self.backend, self.pipeline = rec, rl.entity_name(root), backend, pipeline
        self.top_k, self.motion_period_s = int(top_k), float(motion_period_s)
        self.step = 0  # attempts so far in this run (the ``attempt`` timeline)
        self._clock_s = 0.0  # the ``motion_s`` timeline: simulated time, run-wide
        self._t0 = self._last_sample = None
        self._attempt_start_s = 0.0
        self._planned = False
        self._shown: set[int] = set()
        rec.add_root(self.root)
        rl.log_world(rec, self.root)
        rl.log_arm_style(rec, self.root)
        self._path: list[tuple[float, np.ndarray]] = []  # (motion_s, q) of the current motion, sent in one go
        rl.log_label_classes(rec, self.root)
        if hasattr(backend, "arm_observer"):
            backend.arm_observer = self.arm_sample

    def detach(self) -> None:
        """Stop observing the backend's arm (the run is over)."""
        self._flush_path()
        if getattr(self.backend, "arm_observer", None) == self.arm_sample:
            self.backend.arm_observer = None

    def start_experiment(self, index: int, seed: int) -> None:
        """A new scene is on the table: draw its objects' meshes (before its first attempt)."""
        self.rec.at(attempt=self.step + 1, experiment=index + 1, motion_s=self._clock_s)
        for key in self._shown:
            rl.clear_object(self.rec, self.root, key)
        self._shown = set()
        if not isinstance(self.backend, SceneBackend) or getattr(self.backend, "scene", None) is None:
            return
        for obj in self.backend.scene.objects:
            mesh = self.backend.lookup(obj.object_id).mesh()
            rl.log_object_mesh(self.rec, self.root, obj.instance, obj.name, mesh.vertices, mesh.faces)
            self._shown.add(int(obj.instance))

    def on_plan(self, frame: Frame, grasp: Grasp | None, outcome_follows: bool = False) -> None:
        """The frame and the planner's view of it, before ``grasp`` (world frame) is executed. A
        ``None`` grasp ends the experiment (``no_grasp``) unless ``outcome_follows`` (an
        :meth:`on_attempt` will say what happened, as for the env's invalid actions)."""
        self._flush_path()  # a motion no on_attempt followed
        self.step += 1
        self._planned = True
        self._clock_s += 1.0  # a gap between attempts on the motion timeline
        self._t0 = self._last_sample = None
        self._attempt_start_s = self._clock_s
        self.rec.at(attempt=self.step, motion_s=self._clock_s)
        self._log_frame(frame)
        self._log_objects()
        self._log_planner()
        rl.log_chosen(self.rec, self.root, grasp)
        rig = getattr(self.backend, "rig", None)
        if rig is not None:
            rl.log_arm(self.rec, self.root, rig.arm.joint_positions(), rig.T_world_base)
        if grasp is None and not outcome_follows:
            rl.log_outcome(self.rec, self.root, "no_grasp", False, "the planner found no grasp")

    def arm_sample(self, t_s: float, q) -> None:
        """The arm's joints ``q`` (6,) rad at simulated time ``t_s`` (called during each motion)."""
        if self._last_sample is not None and t_s - self._last_sample < self.motion_period_s - 1e-9:
            return
        if self._t0 is None:
            self._t0 = t_s
        self._last_sample = t_s
        self._clock_s = max(self._clock_s, self._attempt_start_s + t_s - self._t0)
        self._path.append((self._clock_s, np.array(q, dtype=np.float64)))

    def _flush_path(self) -> None:
        if self._path:
            times, qs = zip(*self._path)
            rl.log_arm_path(self.rec, self.root, times, qs, self.backend.rig.T_world_base, self.step)
        self._path = []

    def on_attempt(self, record, frame: Frame) -> None:
        """The attempt's outcome (a ``grasping.trials.AttemptRecord``) and its contacts. A
        ``plugin_error`` attempt never reached :meth:`on_plan`: its frame is drawn here."""
        self._flush_path()
        if not self._planned:
            self.step += 1
            self._clock_s += 1.0
            self.rec.at(attempt=self.step, motion_s=self._clock_s)
            self._log_frame(frame)
            rl.log_chosen(self.rec, self.root, None)
        self._planned = False
        self.rec.at(attempt=self.step, motion_s=self._clock_s)
        parts = (f"stage {record.stage}" if record.stage else "", record.contact, getattr(record, "error", ""))
        text = ", ".join(p for p in parts if p)
        rl.log_outcome(self.rec, self.root, record.kind, record.success, text)
        rl.log_contact(self.rec, self.root, record.peak_force_n, record.bodies)
        if record.grasp:
            rl.log_chosen(self.rec, self.root, Grasp.from_row(record.grasp), record.success)

    # -- parts of on_plan ----------------------------------------------------------------------
    def _log_frame(self, frame: Frame) -> None:
        h, w = frame.depth_m.shape
        rl.log_camera(self.rec, self.root, frame.K, frame.T_world_cam, (w, h))
        if frame.rgb is not None:
            rl.log_rgb(self.rec, self.root, frame.rgb)
        rl.log_depth(self.rec, self.root, "raw", frame.depth_m)
        if "depth_gt" in frame.extras:
            rl.log_depth(self.rec, self.root, "gt", frame.extras["depth_gt"])
        rl.log_labels(self.rec, self.root, frame.extras.get("mask"), failure_labels_of(frame))

    def _log_objects(self) -> None:
        if not isinstance(self.backend, SceneBackend) or not self._shown:
            return
        poses = self.backend.object_poses()
        for key in sorted(self._shown - set(poses)):
            rl.clear_object(self.rec, self.root, key)
        self._shown &= set(poses)
        for key in sorted(self._shown):
            rl.log_object_pose(self.rec, self.root, key, poses[key])

    def _log_planner(self) -> None:
        last = getattr(self.pipeline, "last", None) or {}
        if last.get("depth_m") is not None:
            rl.log_depth(self.rec, self.root, "planner", last["depth_m"])
        if last.get("cloud") is not None:
            rl.log_cloud(self.rec, self.root, last["cloud"])
        if last.get("grasps") is not None and self.top_k:
            rl.log_candidates(self.rec, self.root, last["grasps"], self.top_k)
