"""grasping.execute against fake devices: the plan's poses and every outcome kind."""

from __future__ import annotations

import numpy as np
import pytest

from grasping.device_protocols import MotionResult, Rig
from grasping.execute import ExecuteConfig, execute_grasp, tcp_goal
from grasping.grasp_group import Grasp

R_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


class FakeArm:
    def __init__(self, fail_at=None, collision=False, reach=True):
        self.targets, self.waited = [], 0.0
        self._T = _pose(R_DOWN, [0.4, 0.0, 0.4])
        self.fail_at, self.collision, self.reach = fail_at, collision, reach

    def joint_positions(self):
        return np.zeros(6)

    def tcp_pose(self):
        return self._T.copy()

    def move_joints(self, q, speed_rps, accel_rps2):
        return MotionResult(True)

    def move_linear(self, T_base_tcp, speed_mps, accel_mps2):
        self.targets.append(np.array(T_base_tcp))
        if self.fail_at == len(self.targets):
            return MotionResult(False, "wrist_3_link <-> table" if self.collision else None, "x")
        self._T = np.array(T_base_tcp)
        return MotionResult(True)

    def stop(self):
        pass

    def reachable(self, T_base_tcp):
        return self.reach

    def wait(self, duration_s):
        self.waited += duration_s


class FakeGripper:
    def __init__(self, closed_width=0.04, holding=(True, True)):
        self.closed_width, self.holding, self.checks = closed_width, list(holding), 0

    def open(self):
        return 0.085

    def close(self, force_n, speed_mps):
        return self.closed_width

    def width(self):
        return self.closed_width

    def is_holding(self):
        self.checks += 1
        return self.holding[min(self.checks, len(self.holding)) - 1]

    def held_object(self):
        return 7 if self.holding[-1] else None


class FakeCamera:
    def __init__(self, T):
        self._T = T

    def capture(self):
        raise NotImplementedError

    def T_world_cam(self):
        return self._T


def _rig(arm=None, gripper=None, T_world_base=None, T_world_cam=None):
    T_world_base = _pose(np.eye(3), [-0.5, 0.1, 0.0]) if T_world_base is None else T_world_base
    return Rig(arm or FakeArm(), gripper or FakeGripper(),
               FakeCamera(np.eye(4) if T_world_cam is None else T_world_cam), T_world_base)


def test_execute_grasp_refuses_anything_but_a_grasp():
    with pytest.raises(TypeError, match="Grasp"):
        execute_grasp(_rig(), (_pose(R_DOWN, [0.0, 0.0, 0.04]), 0.05, 0.02))


def test_plan_poses_pregrasp_approach_lift():
    rig = _rig()
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0.0, 0.0, 0.04]), 0.05, 0.02))
    assert out.success and out.kind == "success" and out.object_id == 7
    T_wb = rig.T_world_base
    pre, goal, lift = (T_wb @ T for T in rig.arm.targets)
    np.testing.assert_allclose(goal[:3, 3], [0.0, 0.0, 0.02], atol=1e-12)  # depth along approach
    np.testing.assert_allclose(pre[:3, 3], [0.0, 0.0, 0.12], atol=1e-12)  # 10 cm back
    np.testing.assert_allclose(lift[:3, 3], [0.0, 0.0, 0.17], atol=1e-12)  # 15 cm up
    np.testing.assert_allclose(goal[:3, :3], R_DOWN, atol=1e-12)
    assert rig.arm.waited == pytest.approx(2.0)


def test_camera_frame_grasp_moved_to_the_world_and_flip_symmetry():
    T_world_cam = _pose(np.eye(3), [0.0, 0.0, 0.6]) @ _pose(np.diag([1.0, -1.0, -1.0]), [0, 0, 0])
    rig = _rig(T_world_cam=T_world_cam)
    grasp_cam = Grasp(np.linalg.inv(T_world_cam) @ _pose(R_DOWN, [0.1, 0.0, 0.04]), 0.03, 0.0)
    T_goal = tcp_goal(rig, grasp_cam.transformed(T_world_cam), pregrasp_m=0.1)
    np.testing.assert_allclose(T_goal, _pose(R_DOWN, [0.1, 0.0, 0.04]), atol=1e-12)
    # A grasp turned by pi about its approach is the same grasp: the closer twin is used.
    flipped = _pose(R_DOWN, [0.1, 0.0, 0.04]) @ np.diag([1.0, -1.0, -1.0, 1.0])
    execute_grasp(rig, Grasp(flipped, 0.03, 0.0))
    np.testing.assert_allclose((rig.T_world_base @ rig.arm.targets[1])[:3, :3], R_DOWN, atol=1e-12)
    assert tcp_goal(_rig(FakeArm(reach=False)), Grasp(flipped, 0.03, 0.0), pregrasp_m=0.1) is None


@pytest.mark.parametrize("arm, gripper, kind, stage", [
    (FakeArm(reach=False), None, "unreachable", "plan"),
    (FakeArm(fail_at=1), None, "unreachable", "pregrasp"),
    (FakeArm(fail_at=2, collision=True), None, "collision", "approach"),
    (None, FakeGripper(closed_width=0.0005), "empty", "close"),
    (None, FakeGripper(holding=(False,)), "empty", "close"),
    (None, FakeGripper(holding=(True, False)), "slipped", "lift"),
    (None, FakeGripper(holding=(True, True, False)), "slipped", "hold"),
    (FakeArm(fail_at=3, collision=True), None, "collision", "lift"),
])
def test_failure_kinds(arm, gripper, kind, stage):
    out = execute_grasp(_rig(arm, gripper), Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02))
    assert not out.success and out.kind == kind and out.details["stage"] == stage


def test_config_validation():
    with pytest.raises(ValueError, match="lift_m"):
        ExecuteConfig(lift_m=0.0)


def test_preshape_opens_to_grasp_width_plus_margin():
    class PreshapeGripper(FakeGripper):
        opened_to = None

        def open_to(self, width_m):
            self.opened_to = width_m
            return width_m

    gripper = PreshapeGripper()
    execute_grasp(_rig(gripper=gripper), Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.03, 0.02))
    assert gripper.opened_to == pytest.approx(0.05)
    gripper = PreshapeGripper()
    execute_grasp(_rig(gripper=gripper), Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.03, 0.02),
                  ExecuteConfig(preshape_margin_m=None))
    assert gripper.opened_to is None


def test_guarded_retry_needs_an_arm_that_offers_it_and_refuses_before_moving():
    arm = FakeArm()
    with pytest.raises(ValueError, match="move_until_contact"):
        execute_grasp(_rig(arm=arm), Grasp(_pose(R_DOWN, [0.4, 0.0, 0.1]), 0.04, 0.02),
                      ExecuteConfig(guarded_retry_m=0.03))
    assert arm.targets == []  # nothing moved
    with pytest.raises(ValueError, match="guard_force_n"):
        ExecuteConfig(guarded_retry_m=0.03, guard_force_n=0.0)
    with pytest.raises(ValueError, match="move_until_contact"):
        execute_grasp(_rig(arm=arm), Grasp(_pose(R_DOWN, [0.4, 0.0, 0.1]), 0.04, 0.02),
                      ExecuteConfig(guarded_approach_n=20.0))
    assert arm.targets == []
    with pytest.raises(ValueError, match="guarded_approach_n > 0"):
        ExecuteConfig(guarded_approach_n=0.0)
