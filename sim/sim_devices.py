"""Simulated devices (``grasping.device_protocols`` Protocols) over a MuJoCo or pybullet robot world.

``make_world(config, objects)`` builds the engine chosen by ``config.engine``; ``SimArm`` and
``SimGripper`` drive it through the same small world interface (``arm_q``, ``set_arm_target``,
``set_gripper_target``, ``step``, ``robot_contact_forces``, ``finger_contacts``, ...), so everything
above them runs unchanged on either engine. ``SimTracker`` reports object marker poses with
noise, line-of-sight occlusion and dropouts. ``SimCamera`` (in ``sim.sim_camera``) renders the current physics state.

Collision reporting is a protective stop on contact force and pushed objects, as a real UR5e
(``sim.protective_stop``): light contacts (a finger pad brushing the grasp target, fingertips
grazing the table) pass; a summed external contact force above the UR limit, or an object the
robot touched pushed beyond its displacement or tilt limit, stops the motion when
``stop_on_collision`` is set. Every motion reports its peak force and the bodies it touched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasping.device_protocols import MotionResult, Rig, TrackedPose
from grasping.robot_model import (GRIP_FORCE_RANGE_N, GRIP_SPEED_RANGE_MPS, GRIPPER_STROKE_M,
                                   MAX_JOINT_ACCEL_RPS2, MAX_JOINT_SPEED_RPS, MAX_TCP_ACCEL_MPS2,
                                   MAX_TCP_SPEED_MPS, forward_kinematics, solve_ik)
from sim.physics.motion import cartesian_to_joints, interpolate_waypoints, plan_joint, plan_linear
from sim.physics.mujoco_robot import MujocoRobotWorld
from sim.physics.robot_config import (FINGER_CLOSED_RAD, Q_SEED, TORQUE_PER_NEWTON_M, RobotWorldConfig,
                                      T_tool0_tcp, angle_from_width)
from sim.protective_stop import ContactMonitor, ProtectiveStopConfig


def make_world(config: RobotWorldConfig, objects=()):
    """The robot world of ``config.engine``; ``objects`` = sequence of (id, spec, T_world_obj)."""
    if config.engine == "mujoco":
        world = MujocoRobotWorld(config, objects)
    else:
        from sim.physics.pybullet_robot import PybulletRobotWorld

        world = PybulletRobotWorld(config, objects)
    world.reset_arm(home_joints(config))
    return world


def home_joints(config: RobotWorldConfig) -> np.ndarray:
    """Joint angles (6,) of the home TCP pose, nearest the elbow-up seed posture."""
    T_base_tcp = np.linalg.inv(config.T_world_base) @ config.T_world_home_tcp
    sol = solve_ik(T_base_tcp @ np.linalg.inv(T_tool0_tcp()), np.array(Q_SEED))
    if not sol.reachable:
        raise ValueError(f"home_tcp_xyz {config.home_tcp_xyz} is unreachable: {sol.reason}")
    return sol.q


def _check_caps(name: str, value: float, limit: float) -> None:
    if not 0 < value <= limit:
        raise ValueError(f"{name} must be in (0, {limit:g}], got {value}")


@dataclass
class _GraspState:
    closed: bool = False  # finger-object contacts are expected while closed


class SimArm:
    """``Arm`` over a robot world: trapezoidal joint and Cartesian motions, protective stop."""

    def __init__(self, world, state: _GraspState, stop_on_collision: bool = True,
                 settle_tol_rad: float = 2e-3, settle_timeout_s: float = 0.5,
                 protective_stop: ProtectiveStopConfig = ProtectiveStopConfig()):
        self._world = world
        self._state = state
        self.stop_on_collision = stop_on_collision
        self.protective_stop = protective_stop
        self.target: int | None = None
        self._tol = settle_tol_rad
        self._settle_s = settle_timeout_s
        # optional ``observer(t_s, q)``, called after every physics step of a motion (visual logs
        # sample the arm's path through it: envs/rerun_trials.py)
        self.observer = None

    def set_target(self, object_id: int | None) -> None:
        """The object the next grasp aims at: it may be nudged more than the others."""
        self.target = None if object_id is None else int(object_id)

    def joint_positions(self) -> np.ndarray:
        return self._world.arm_q()

    def tcp_pose(self) -> np.ndarray:
        """``T_base_tcp`` from the measured joints (analytic FK + the fixed TCP offset)."""
        return forward_kinematics(self._world.arm_q()) @ self._world.T_flange_tcp

    def move_joints(self, q, speed_rps: float = 1.0, accel_rps2: float = 2.0) -> MotionResult:
        """Joint move to ``q`` (6,) rad; caps up to ``MAX_JOINT_SPEED_RPS`` / ``MAX_JOINT_ACCEL_RPS2``."""
        _check_caps("speed_rps", speed_rps, MAX_JOINT_SPEED_RPS)
        _check_caps("accel_rps2", accel_rps2, MAX_JOINT_ACCEL_RPS2)
        traj = plan_joint(self._world.arm_q(), np.asarray(q, dtype=np.float64), speed_rps,
                          accel_rps2)
        return self._run(lambda ts: np.array([traj.sample(t) for t in ts]), traj.duration, traj.q1)

    def move_linear(self, T_base_tcp, speed_mps: float = 0.25, accel_mps2: float = 0.5) -> MotionResult:
        """Straight TCP move to ``T_base_tcp``; not executed (reported) if a waypoint is
        unreachable or would need a joint faster than ``MAX_JOINT_SPEED_RPS``."""
        return self._linear(T_base_tcp, speed_mps, accel_mps2, None)

    def move_until_contact(self, T_base_tcp, speed_mps: float, accel_mps2: float, force_n: float) -> MotionResult:
        """:meth:`move_linear` that stops where the gripper's summed contact force first reaches
        ``force_n`` newtons (a guarded move, as a UR's ``moveUntilContact``): completed, with the
        message ``"stopped at contact ..."``. The protective stop still applies to the rest."""
        if not force_n > 0:
            raise ValueError(f"force_n must be > 0, got {force_n}")
        return self._linear(T_base_tcp, speed_mps, accel_mps2, float(force_n))

    def _linear(self, T_base_tcp, speed_mps: float, accel_mps2: float, guard_n: float | None) -> MotionResult:
        _check_caps("speed_mps", speed_mps, MAX_TCP_SPEED_MPS)
        _check_caps("accel_mps2", accel_mps2, MAX_TCP_ACCEL_MPS2)
        traj = plan_linear(self.tcp_pose(), T_base_tcp, speed_mps, accel_mps2)
        times, qs, reason = cartesian_to_joints(traj, self._world.arm_q(), self._world.T_flange_tcp,
                                                dt_s=0.02, max_joint_speed_rps=MAX_JOINT_SPEED_RPS)
        if reason:
            return MotionResult(False, None, f"not executed: {reason}")
        return self._run(lambda ts: interpolate_waypoints(times, qs, ts), traj.duration, qs[-1], guard_n)

    def stop(self) -> None:
        self._world.set_arm_target(self._world.arm_q())

    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        """Whether the analytic IK has a solution within the joint limits for ``T_base_tcp``."""
        T_base_flange = np.asarray(T_base_tcp, dtype=np.float64) @ np.linalg.inv(
            self._world.T_flange_tcp)
        return solve_ik(T_base_flange, self._world.arm_q()).reachable

    def wait(self, duration_s: float) -> None:
        """Hold the current joint targets while ``duration_s`` of simulated time passes."""
        if duration_s < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        self._world.step(int(round(duration_s / self._world.dt)))

    def _run(self, targets, duration_s: float, q_goal: np.ndarray, guard_n: float | None = None) -> MotionResult:
        """Servo along ``targets(times (n,) s) -> joint targets (n, 6)``, one per physics step;
        with ``guard_n``, stop (completed) once the gripper's contact force reaches it."""
        w = self._world
        every = w.config.collision_check_every
        monitor = ContactMonitor(w, self.protective_stop, self.target, self._state.closed)
        n_move = int(np.ceil(duration_s / w.dt))
        n_total = n_move + int(np.ceil(self._settle_s / w.dt))
        q_target = targets(np.minimum(np.arange(1, n_total + 1) * w.dt, duration_s))  # all at once
        first = None
        for i in range(n_total):
            w.set_arm_target(q_target[i])
            w.step()
            if self.observer is not None:
                self.observer(w.time_s, w.arm_q())
            if i % every == 0:
                hit = monitor.check()
                first = first or hit
                if hit and self.stop_on_collision:
                    self.stop()
                    return self._result(False, monitor, hit, f"protective stop ({hit[1]}) at "
                                                             f"t={i * w.dt:.3f}s of {duration_s:.3f}s")
                if guard_n is not None and monitor.gripper_force_n >= guard_n:
                    self.stop()
                    return self._result(True, monitor, first, f"stopped at contact ({monitor.gripper_force_n:.1f} N) "
                                                              f"at t={i * w.dt:.3f}s of {duration_s:.3f}s")
            if i >= n_move and np.max(np.abs(w.arm_q() - q_goal)) < self._tol:
                return self._result(True, monitor, first, "")
        err = float(np.max(np.abs(w.arm_q() - q_goal)))
        if first is None and monitor.touched:  # held back by a contact below the stop limit
            pair = max(monitor.touched, key=monitor.touched.get)
            first = (f"{pair[0]} <-> {pair[1]}", "blocked")
        return self._result(False, monitor, first, f"target not reached: error {err:.4f} rad")

    @staticmethod
    def _result(completed: bool, monitor: ContactMonitor, hit, message: str) -> MotionResult:
        return MotionResult(completed, hit[0] if hit else None, message,
                            round(monitor.peak_force_n, 2), monitor.bodies())


class SimGripper:
    """``Gripper`` over the 2F-85 driver joint: position servo with a torque cap from the force."""

    def __init__(self, world, state: _GraspState, max_force_n: float | None = None):
        self._world = world
        self._state = state
        self._max_force = max_force_n or world.config.grip_force_max_n

    def open(self, timeout_s: float = 1.5) -> float:
        """Open fully (85 mm); returns the pad gap in metres."""
        return self.open_to(GRIPPER_STROKE_M, timeout_s)

    def open_to(self, width_m: float, timeout_s: float = 1.5) -> float:
        """Move the fingers to a pad gap of ``width_m`` (clipped to the stroke); returns the gap."""
        if width_m < 0:
            raise ValueError(f"width_m must be >= 0, got {width_m}")
        self._state.closed = False
        w = self._world
        target = angle_from_width(min(width_m, GRIPPER_STROKE_M + 0.001))
        w.set_gripper_target(target, 2.0)
        for _ in range(int(timeout_s / w.dt)):
            w.step()
            if abs(w.finger_rad() - target) < 0.01:
                break
        return self.width()

    def close(self, force_n: float = 40.0, speed_mps: float = 0.1, timeout_s: float = 2.0) -> float:
        """Close at ``speed_mps`` until stalled; the grip force is about ``force_n`` newtons."""
        lo_f, hi_f = GRIP_FORCE_RANGE_N[0], min(GRIP_FORCE_RANGE_N[1], self._max_force)
        lo_v, hi_v = GRIP_SPEED_RANGE_MPS
        if not (lo_f <= force_n <= hi_f and lo_v <= speed_mps <= hi_v):
            raise ValueError(f"force_n must be in [{lo_f}, {hi_f}] N and speed_mps in [{lo_v}, "
                             f"{hi_v}] m/s (the 2F-85's ranges), got {force_n}, {speed_mps}")
        self._state.closed = True
        w = self._world
        rate = speed_mps * FINGER_CLOSED_RAD / GRIPPER_STROKE_M  # rad/s of the driver joint
        target, still, last = w.finger_rad(), 0, w.finger_rad()
        for _ in range(int(timeout_s / w.dt)):
            target = min(FINGER_CLOSED_RAD, target + rate * w.dt)
            w.set_gripper_target(target, force_n * TORQUE_PER_NEWTON_M)
            w.step()
            angle = w.finger_rad()
            still = still + 1 if abs(angle - last) < 0.02 * w.dt else 0
            last = angle
            if target >= FINGER_CLOSED_RAD and (still * w.dt > 0.1):
                break
        return self.width()

    def width(self) -> float:
        return max(0.0, self._world.pad_gap_m())

    def is_holding(self) -> bool:
        return self.held_object() is not None or self._touching_both()

    def held_object(self) -> int | None:
        """Id of the object touching both fingers and not the table, else ``None``.

        The contacts are the simulator's ground truth, so no finger-angle test ("fingers not
        fully closed", as VGN's success check) is needed; such a test would drop the thin walls
        held at rims: a 1 mm PP wall leaves the pads at the model's 1.5 mm closed gap."""
        w = self._world
        left, right = w.finger_contacts()
        both = sorted((left & right) - w.objects_on_table())
        return both[0] if both else None

    def one_sided_contact(self) -> np.ndarray | None:
        """When exactly one finger touches an object: the world unit vector (3,) from the other
        finger's pad to that finger's, along the closing axis; else ``None`` (no finger, or both).
        The simulator's contacts stand in for what a wrist force-torque sensor tells a real cell."""
        left, right = self._world.finger_contacts()
        if bool(left) == bool(right):
            return None
        pad_left, pad_right = self._world.pad_positions()
        towards = pad_left - pad_right if left else pad_right - pad_left
        return towards / np.linalg.norm(towards)

    def _touching_both(self) -> bool:
        left, right = self._world.finger_contacts()
        return bool(left & right)


class SimTracker:
    """``Tracker`` of the objects' markers: millimetre noise, line-of-sight and random dropouts.

    A marker is reported when the tracker sees it: with ``line_of_sight`` (a
    :class:`sim.collect.markers.LineOfSight`) when enough of its spheres are in view and not hidden
    behind the scene's meshes, and then also not lost to a random ``dropout`` (reflections, a
    person passing). Noise is added to every reported pose (docs/collection.md).

    Args:
        world: the pose source (``object_ids``, ``object_pose(id)``, ``time_s``): a robot world or
            a static scene.
        T_world_tracker: 4x4 pose of the tracker in the world (it looks along its +z), or a
            callable returning it now (a tracker mounted on a moving rig).
        T_obj_marker: dict object id -> 4x4 marker pose on the object (default identity).
        noise_m: std-dev of the position noise per axis, metres (default 0.5 mm).
        noise_rad: std-dev of the rotation noise (axis-angle components), radians (default 0.2°).
        dropout: probability in [0, 1) that a visible marker is missing from one reading.
        seed: seed of the noise generator.
        line_of_sight: optional occlusion and field-of-view test of the marker spheres.
        ids: the object ids that carry a marker (default every id of ``world``).
    """

    def __init__(self, world, T_world_tracker=None, T_obj_marker=None, noise_m: float = 5e-4,
                 noise_rad: float = float(np.radians(0.2)), dropout: float = 0.0, seed: int = 0,
                 line_of_sight=None, ids=None):
        if noise_m < 0 or noise_rad < 0 or not 0 <= dropout < 1:
            raise ValueError(f"need noise_m, noise_rad >= 0 and 0 <= dropout < 1, got "
                             f"{noise_m}, {noise_rad}, {dropout}")
        self._world = world
        if callable(T_world_tracker):
            self._pose_fn = T_world_tracker
        else:
            fixed = np.eye(4) if T_world_tracker is None else np.asarray(T_world_tracker, dtype=np.float64)
            self._pose_fn = lambda: fixed
        self._markers = dict(T_obj_marker or {})
        self._noise = (noise_m, noise_rad)
        self._dropout = dropout
        self._rng = np.random.default_rng(seed)
        self._los = line_of_sight
        self._ids = None if ids is None else [int(i) for i in ids]

    def T_world_tracker(self) -> np.ndarray:
        """The tracker's pose now (4x4, world frame)."""
        return np.asarray(self._pose_fn(), dtype=np.float64)

    def _visible(self, ids, T_world_tracker) -> set:
        if self._los is None:
            return set(ids)
        poses = {i: self._world.object_pose(i) for i in self._world.object_ids}
        spheres = {i: self._los.marker_spheres(poses[i], self._markers.get(i, np.eye(4))) for i in ids}
        counts = self._los.visible_spheres(T_world_tracker, poses, spheres)
        return {i for i, n in counts.items() if n >= self._los.config.min_spheres}

    def poses(self) -> dict[int, TrackedPose]:
        from scipy.spatial.transform import Rotation

        ids = self._ids if self._ids is not None else [int(i) for i in self._world.object_ids]
        T_world_tracker = self.T_world_tracker()
        T_tracker_world = np.linalg.inv(T_world_tracker)
        visible = self._visible(ids, T_world_tracker)
        out = {}
        for oid in ids:
            if self._rng.random() < self._dropout or oid not in visible:
                continue
            T = T_tracker_world @ self._world.object_pose(oid) @ self._markers.get(oid, np.eye(4))
            dp = self._rng.normal(0.0, self._noise[0], 3)
            dr = self._rng.normal(0.0, self._noise[1], 3)
            noisy = T.copy()
            noisy[:3, :3] = Rotation.from_rotvec(dr).as_matrix() @ T[:3, :3]
            noisy[:3, 3] += dp
            out[int(oid)] = TrackedPose(noisy, float(np.linalg.norm(dp)), self._world.time_s)
        return out


class NoCamera:
    """Placeholder ``Camera`` for rigs without rendering: ``capture`` raises."""

    def capture(self):
        raise RuntimeError("this rig was built without a camera (pass camera= to make_sim_rig)")


def make_sim_rig(config: RobotWorldConfig, objects=(), camera=None, tracker_kwargs=None,
                 stop_on_collision: bool = True,
                 protective_stop: ProtectiveStopConfig = ProtectiveStopConfig()):
    """Build the world of ``config.engine`` and a ``Rig`` of simulated devices over it.

    Returns:
        ``(rig, world)``; ``camera`` may be a callable ``world -> Camera`` (e.g. a
        :class:`sim.sim_camera.SimCamera` factory) or ``None``.
    """
    world = make_world(config, objects)
    state = _GraspState()
    tracker = SimTracker(world, **(tracker_kwargs or {}))
    rig = Rig(arm=SimArm(world, state, stop_on_collision, protective_stop=protective_stop), gripper=SimGripper(world, state),
              camera=camera(world) if camera is not None else NoCamera(),
              T_world_base=world.T_world_base.copy(), tracker=tracker)
    return rig, world
