"""Every step of ``TransparentGrasp-v0`` in one Rerun recording, logged as the trials log an attempt.

    env = RerunRecorder(gymnasium.make("TransparentGrasp-v0", depth="inpaint"), "steps.rrd")

Each ``reset`` is an experiment (the scene's object meshes), each ``step`` an attempt on the
``attempt`` timeline: the frame the action was planned on (RGB, raw and ground-truth depth under
the pinhole, the transparent mask, the failure labels, the env's ``depth_completed`` when it has a
``depth`` source), the action's grasp in the world frame, the arm's motion on ``motion_s``, the
outcome (``info["kind"]``) and the contacts. The layout is ``envs/rerun_log.py``'s.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym

from envs.action_check import check_action
from envs.rerun_log import Recording
from envs.rerun_trials import TrialRecorder
from envs.transparent_grasp import action_to_grasp


class RerunRecorder(gym.Wrapper):
    """Logs every step of a ``TransparentGraspEnv`` (possibly wrapped) to ``path`` (a ``.rrd`` file).

    Args:
        env: the env. path: the recording, written atomically on :meth:`close`.
        root: entity path of the run in the recording.
        motion_period_s: simulated seconds between two logged arm poses.
    """

    def __init__(self, env: gym.Env, path, root: str = "env", motion_period_s: float = 0.05):
        super().__init__(env)
        self.rec = Recording(path)
        self._planner = SimpleNamespace(last={})  # what the recorder draws as the planner's depth
        self.recorder = TrialRecorder(self.rec, root, env.unwrapped.backend, self._planner,
                                      motion_period_s=motion_period_s)
        self._episodes, self._obs = 0, None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.recorder.start_experiment(self._episodes, int(kwargs.get("seed") or 0))
        self._episodes += 1
        self._obs = obs
        return obs, info

    def step(self, action):
        base = self.env.unwrapped
        check_action(action, base.action_space)  # an invalid action raises before anything is logged
        frame = base.frame
        try:
            grasp = action_to_grasp(action)
            grasp = grasp.transformed(frame.T_world_cam) if base.action_frame == "camera" else grasp
        except ValueError:  # the env records it as an "invalid" step
            grasp = None
        completed = None if self._obs is None else self._obs.get("depth_completed")
        self._planner.last = {} if completed is None else {"depth_m": completed}
        self.recorder.on_plan(frame, grasp, outcome_follows=True)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.recorder.on_attempt(_record(info, grasp), frame)
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def close(self):
        self.recorder.detach()
        self.rec.close()
        super().close()


def _record(info: dict, grasp) -> SimpleNamespace:
    """The fields of a ``grasping.trials.AttemptRecord`` that the recorder draws, from a step's ``info``."""
    return SimpleNamespace(kind=str(info.get("kind", "")), success=bool(info.get("success", False)),
                           stage=str(info.get("stage", "")), contact="", error=str(info.get("plugin_error", "")),
                           peak_force_n=float(info.get("peak_force_n", 0.0)), bodies=str(info.get("contacts", "")),
                           grasp=() if grasp is None else tuple(float(v) for v in grasp.row()))
