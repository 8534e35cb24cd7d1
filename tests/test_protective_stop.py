"""The protective stop's rule on a scripted world: force limit, pushed objects, the grip."""

from __future__ import annotations

import numpy as np
import pytest

from sim.protective_stop import ContactMonitor, ProtectiveStopConfig


class ScriptedWorld:
    """Contacts and object poses set by the test."""

    def __init__(self, poses):
        self.poses = {k: np.array(v, dtype=np.float64) for k, v in poses.items()}
        self.contacts = []

    @property
    def object_ids(self):
        return tuple(self.poses)

    def object_pose(self, oid):
        return self.poses[oid].copy()

    def robot_contact_forces(self):
        return list(self.contacts)

    @staticmethod
    def is_gripper_body(link):
        return link.startswith("g_")


def _moved(dx=0.0, tilt_deg=0.0):
    a = np.radians(tilt_deg)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    T[0, 3] = dx
    return T


def test_summed_normal_force_above_the_limit_stops():
    world = ScriptedWorld({1: np.eye(4)})
    monitor = ContactMonitor(world, ProtectiveStopConfig(force_limit_n=150.0), target=1, closed=False)
    world.contacts = [("g_left_inner_finger_pad", "obj1", 60.0), ("wrist_3_link", "table", 80.0)]
    assert monitor.check() is None and monitor.peak_force_n == pytest.approx(140.0)
    world.contacts = [("g_left_inner_finger_pad", "obj1", 60.0), ("wrist_3_link", "table", 100.0)]
    contact, reason = monitor.check()
    assert contact == "wrist_3_link <-> table" and "160 N > 150 N" in reason
    assert monitor.bodies() == ("wrist_3_link <-> table", "g_left_inner_finger_pad <-> obj1")


def test_target_may_be_nudged_further_than_a_neighbour():
    world = ScriptedWorld({1: np.eye(4), 2: np.eye(4)})
    monitor = ContactMonitor(world, ProtectiveStopConfig(), target=1, closed=False)
    world.contacts = [("g_left_inner_finger_pad", "obj1", 2.0)]
    world.poses[1] = _moved(dx=0.02)  # 20 mm: within the target's 30 mm
    assert monitor.check() is None
    world.contacts = [("g_right_inner_finger", "obj2", 1.0)]
    world.poses[2] = _moved(tilt_deg=12.0)  # the neighbour tips past 10 degrees
    contact, reason = monitor.check()
    assert contact == "g_right_inner_finger <-> obj2" and "object pushed" in reason
    world.poses[1] = _moved(dx=0.04)
    assert "target pushed 40 mm" in ContactMonitor._pushed(monitor)[1]


def test_an_object_moved_without_robot_contact_does_not_stop():
    world = ScriptedWorld({1: np.eye(4), 2: np.eye(4)})
    monitor = ContactMonitor(world, ProtectiveStopConfig(), target=1, closed=False)
    world.poses[2] = _moved(dx=0.05)  # settling or knocked by another object: not the robot's push
    assert monitor.check() is None


def test_grip_on_the_held_object_is_not_an_external_force():
    world = ScriptedWorld({1: np.eye(4)})
    monitor = ContactMonitor(world, ProtectiveStopConfig(), target=1, closed=True)
    world.contacts = [("g_left_inner_finger_pad", "obj1", 200.0), ("g_right_inner_finger_pad", "obj1", 200.0)]
    world.poses[1] = _moved(dx=0.15)  # lifted with the gripper
    assert monitor.check() is None and monitor.peak_force_n == 0.0
    world.contacts = [("g_left_inner_finger_pad", "table", 170.0)]
    assert monitor.check()[0] == "g_left_inner_finger_pad <-> table"


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="force_limit_n"):
        ProtectiveStopConfig(force_limit_n=0.0)
