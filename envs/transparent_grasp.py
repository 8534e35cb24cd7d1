"""``TransparentGrasp-v0``: grasp transparent objects off a table, one grasp per step."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from grasping.grasp_group import Grasp
from grasping.robot_model import GRASP_HEIGHT_M
from envs.action_check import check_action
from envs.backends import SIM_IMAGE_SIZE, backend_from_options
from grasping.execute import GraspOutcome
from grasping.trials import PLUGIN_ERROR_CHOICES, AttemptResult, ProtocolState, TrialConfig
from transcg.plugins import PluginFailure

#: Action layout (11 float32): position (3), approach axis (3), closing axis (3), width, depth.
ACTION_SIZE = 11
ACTION_LOW = np.array([-1.5] * 3 + [-1.0] * 6 + [0.0, 0.0], dtype=np.float32)
ACTION_HIGH = np.array([1.5] * 3 + [1.0] * 6 + [0.1, 0.04], dtype=np.float32)


def action_to_grasp(action) -> Grasp:
    """The :class:`Grasp` of an action (in the action's frame); the rotation is Gram-Schmidt of
    (approach, closing). Raises ValueError when the two axes are (nearly) zero or parallel."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_SIZE,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be {ACTION_SIZE} finite floats, got shape {a.shape}")
    x = a[3:6]
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("action approach axis (elements 3..5) is zero")
    x = x / np.linalg.norm(x)
    y = a[6:9] - (a[6:9] @ x) * x
    if np.linalg.norm(y) < 1e-6:
        raise ValueError("action closing axis (elements 6..8) is zero or parallel to the approach")
    y = y / np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, np.cross(x, y)], axis=1)
    pose[:3, 3] = a[:3]
    return Grasp(pose, width_m=a[9], depth_m=a[10], height_m=GRASP_HEIGHT_M)


def grasp_to_action(grasp: Grasp) -> np.ndarray:
    """The action (11,) float32 of a :class:`Grasp` (inverse of :func:`action_to_grasp`)."""
    return np.concatenate([grasp.pose[:3, 3], grasp.approach, grasp.closing,
                           [grasp.width_m, grasp.depth_m]]).astype(np.float32)


class TransparentGraspEnv(gym.Env):
    """One table scene of transparent (optionally also opaque) objects in front of a UR5e + 2F-85.

    **Observation** (``Dict``): ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 raw sensor depth
    in metres, 0 = no measurement; ``intrinsics`` (3, 3) float64; ``camera_pose`` (4, 4) float64
    ``T_world_cam`` (OpenCV camera axes; world z up, table top at z = 0). With
    ``include_ground_truth=True`` also ``depth_gt`` (H, W) float32 metres and ``mask`` (H, W)
    uint8 (1 = transparent object) (simulation only). With ``depth=SPEC`` also ``depth_completed``
    (H, W) float32 metres: what that depth source makes of the frame (``raw``, ``inpaint``,
    ``dfnet``, ``gt``, ``degraded:...`` or a user's plug-in ``MODULE:FACTORY``, ``transcg.plugins``).

    **Action** (``Box(11,)`` float32), one grasp in the GraspNet convention, expressed in the
    camera frame (``action_frame="camera"``, default) or the world frame (``"world"``):
    ``[tx, ty, tz, ax, ay, az, cx, cy, cz, width, depth]``: ``t`` (metres, in [-1.5, 1.5]) is the
    fingertip centre of a zero-depth grasp; ``a`` is the approach direction (gripper x axis) and
    ``c`` the closing direction (gripper y axis), any length, orthonormalised by Gram-Schmidt
    (``c`` loses its component along ``a``); ``width`` in [0, 0.1] m is the jaw opening;
    ``depth`` in [0, 0.04] m pushes the gripper further along the approach. Use
    :func:`grasp_to_action` on a :class:`grasping.grasp_group.Grasp` (``GraspGroup.grasp(i)``).

    **Reward**: 1.0 when the grasp lifts an object (it is then removed from the table), else 0.
    ``info``: ``kind`` (``success | unreachable | collision | empty | slipped | invalid``, and
    ``unsafe`` on the real robot), ``success``, ``target`` (object aimed at), ``removed``, ``lost``,
    ``peak_force_n`` and ``contacts`` (the robot's contacts, ``;``-separated), ``remaining``,
    ``attempts``, ``failures`` (per object), ``end_reason``; ``plugin_error`` (a message) when the
    ``depth`` plug-in failed on this observation: its ``depth_completed`` is then all 0, and with
    ``on_plugin_error="stop"`` the step is truncated (a failure at ``reset`` raises).

    **Invalid actions** raise :class:`envs.action_check.InvalidActionError` (a ValueError naming the
    element and its bound) before anything moves: outside ``action_space`` (checked with
    ``action_space.contains``, as gymnasium's own envs do), NaN/inf, a wrong shape or dtype, a zero
    approach axis, a closing axis parallel to it. Nothing is executed or counted; wrap the env in
    ``gymnasium.wrappers.ClipAction`` for unbounded policies. ``step()`` after the episode ended
    (terminated or truncated) raises RuntimeError: call ``reset()``.

    **Episode end** (the paper's protocol): terminated when the table is clear or one object has
    failed ``max_failures`` (3) times; truncated after ``max_steps`` steps.

    Args (all keyword): ``backend`` sim|real; ``camera`` d435|l515 (|ideal: exact depth);
    ``scene_type`` isolated|cluttered; ``split`` train|test (the object set); ``engine``
    mujoco|pybullet; ``quality`` preview|default; ``image_size`` (w, h); ``num_objects`` (None =
    dataset-like count, int or (lo, hi)); ``object_names``; ``opaque`` (add distractors);
    ``objects_dir`` (user meshes); ``include_ground_truth``; ``max_steps``; ``max_failures``;
    ``action_frame``; ``real_config`` (path, real backend) and ``execute`` (real; default dry run);
    ``render_mode`` None|"rgb_array" (the camera image of the current state); ``depth`` (a depth
    spec, see above), ``on_plugin_error`` continue|stop, ``device`` (torch device of ``depth``).
    Visual logs of every step: ``envs.rerun_env.RerunRecorder(env, "steps.rrd")``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, *, backend: str = "sim", camera: str = "d435", scene_type: str = "cluttered",
                 split: str = "test", engine: str = "mujoco", quality: str = "preview",
                 image_size=SIM_IMAGE_SIZE, num_objects=None, object_names=None, opaque: bool = False,
                 objects_dir=None, include_ground_truth: bool = False, max_steps: int = 24,
                 max_failures: int = 3, action_frame: str = "camera", real_config=None,
                 execute: bool = False, render_mode: str | None = None, depth: str | None = None,
                 on_plugin_error: str = "continue", device: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if action_frame not in ("camera", "world") or max_steps < 1:
            raise ValueError(f"action_frame must be 'camera' or 'world' and max_steps >= 1, got "
                             f"{action_frame!r}, {max_steps}")
        self.render_mode, self.action_frame, self.max_steps = render_mode, action_frame, int(max_steps)
        self.include_ground_truth = bool(include_ground_truth)
        self.trial_config = TrialConfig(max_failures=max_failures)
        if backend == "real" and self.include_ground_truth:
            raise ValueError("include_ground_truth is available with backend='sim' only")
        if on_plugin_error not in PLUGIN_ERROR_CHOICES:
            raise ValueError(f"on_plugin_error must be one of {PLUGIN_ERROR_CHOICES}, got {on_plugin_error!r}")
        self.on_plugin_error, self.depth_source = on_plugin_error, _depth_source(depth, device)
        self.backend, size = backend_from_options(
            backend, camera=camera, scene_type=scene_type, split=split, engine=engine, quality=quality,
            image_size=tuple(image_size), num_objects=num_objects, object_names=object_names,
            opaque=bool(opaque), objects_dir=objects_dir, real_config=real_config, execute=bool(execute))
        self.observation_space = self._observation_space(size)
        self.action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self.state, self.steps, self._frame = None, 0, None
        self._plugin_error = ""
        self._ended = False

    def _observation_space(self, size) -> spaces.Dict:
        w, h = size
        obs = {"rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
               "depth": spaces.Box(0.0, np.inf, (h, w), np.float32),
               "intrinsics": spaces.Box(-np.inf, np.inf, (3, 3), np.float64),
               "camera_pose": spaces.Box(-np.inf, np.inf, (4, 4), np.float64)}
        if self.include_ground_truth:
            obs["depth_gt"] = spaces.Box(0.0, np.inf, (h, w), np.float32)
            obs["mask"] = spaces.Box(0, 1, (h, w), np.uint8)
        if self.depth_source is not None:
            obs["depth_completed"] = spaces.Box(0.0, np.inf, (h, w), np.float32)
        return spaces.Dict(obs)

    def _observe(self) -> dict:
        f = self._frame = self.backend.capture()
        # fresh arrays every call: the backend may hand out the same frame while nothing moves
        obs = {"rgb": np.array(f.rgb, dtype=np.uint8, copy=True),
               "depth": np.nan_to_num(np.array(f.depth_m, dtype=np.float32, copy=True), nan=0.0, posinf=0.0).clip(0),
               "intrinsics": np.array(f.K, dtype=np.float64, copy=True),
               "camera_pose": np.array(f.T_world_cam, dtype=np.float64, copy=True)}
        if self.include_ground_truth:
            obs["depth_gt"] = np.array(f.extras["depth_gt"], dtype=np.float32, copy=True)
            obs["mask"] = np.array(f.extras["mask"], dtype=np.uint8, copy=True)
        self._plugin_error = ""
        if self.depth_source is not None:
            try:
                obs["depth_completed"] = np.array(self.depth_source(f, self.steps), dtype=np.float32, copy=True)
            except PluginFailure as err:  # reported in info; the episode goes on unless told to stop
                self._plugin_error = str(err)
                obs["depth_completed"] = np.zeros(f.depth_m.shape, np.float32)
        return obs

    def _info(self, result=None) -> dict[str, Any]:
        s = self.state
        info = {"remaining": s.remaining(), "attempts": s.attempts, "failures": dict(s.failures),
                "end_reason": s.end_reason() or ""}
        if self._plugin_error:
            info["plugin_error"] = self._plugin_error
        if result is not None:
            o = result.outcome
            info.update(kind=o.kind, success=bool(o.success), stage=str(o.details.get("stage", "")),
                        target=-1 if result.target is None else int(result.target),
                        removed=-1 if result.removed is None else int(result.removed),
                        lost=tuple(result.lost), peak_force_n=float(o.details.get("peak_force_n", 0.0)),
                        contacts=";".join(o.details.get("contacts", ())))
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.backend.reset(int(self.np_random.integers(0, 2**31 - 1)))
        self.state, self.steps = ProtocolState(self.backend.objects(), self.trial_config), 0
        self._ended = False
        obs = self._observe()
        if self._plugin_error and self.on_plugin_error == "stop":
            raise PluginFailure(self._plugin_error)
        return obs, self._info()

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated); call reset() before step()")
        action = check_action(action, self.action_space)  # InvalidActionError: nothing moves, nothing counts
        try:
            grasp = action_to_grasp(action)
            if self.action_frame == "camera":
                grasp = grasp.transformed(self._frame.T_world_cam)
            result = self.backend.attempt(grasp, self._frame)
        except ValueError as err:
            result = AttemptResult(GraspOutcome(False, "invalid", {"stage": "action", "error": str(err)}))
        self.state.record(result)
        self.steps += 1
        reason = self.state.end_reason()
        terminated = reason in ("clear", "failed")
        truncated = not terminated and (reason is not None or self.steps >= self.max_steps)
        obs = self._observe()
        truncated = truncated or (not terminated and bool(self._plugin_error) and self.on_plugin_error == "stop")
        self._ended = terminated or truncated
        return obs, float(result.outcome.success), terminated, truncated, self._info(result)

    @property
    def frame(self):
        """The ``grasping.device_protocols.Frame`` of the latest observation (what an action is planned on)."""
        return self._frame

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return np.array(self.backend.view(), dtype=np.uint8, copy=True)

    def close(self):
        if getattr(self, "backend", None) is not None:
            self.backend.close()


def _depth_source(spec: str | None, device: str | None):
    """The ``depth=`` observation's source (``grasping.depth_sources.FrameDepth``), or ``None``."""
    if spec is None:
        return None
    from grasping.depth_sources import FrameDepth, build_completion

    return FrameDepth(build_completion(spec, device=device))
