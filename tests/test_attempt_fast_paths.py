"""The attempt's faster code paths give bit-for-bit the values of the straightforward computation.

Each test writes the reference (the code these paths replaced: ``np.einsum``, a Slerp per
waypoint, a Python loop over MuJoCo's contact structs) and asserts exact equality, so a change
that moved a single rounding would fail here before it moved a trial's outcome.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from grasping.robot_model import forward_kinematics, ik_solutions
from sim.physics.motion import cartesian_to_joints, plan_linear
from sim.physics.primitives import box_object
from sim.physics.robot_config import RobotWorldConfig
from sim.sim_devices import make_sim_rig
from transcg.geometry import frame_coordinates


def test_frame_coordinates_equal_einsum_bit_for_bit():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(7, 1, 50, 3)) * 0.05
    R = Rotation.random(7 * 4, random_state=2).as_matrix().reshape(7, 4, 3, 3)
    ref = np.einsum("mkj,maji->maki", d[:, 0], R)  # (7, 4, 50, 3)
    x, y, z = frame_coordinates(d, R)
    assert x.shape == (7, 4, 50) and x.flags.c_contiguous
    for i, c in enumerate((x, y, z)):
        np.testing.assert_array_equal(c, ref[..., i])
    # one frame per row of points, as the clearance check uses it
    pts, Rn = rng.normal(size=(30, 3)), R[:, 0]
    t = rng.normal(size=(7, 3))
    ref = np.einsum("npj,nji->npi", pts[None] - t[:, None], Rn)
    for i, c in enumerate(frame_coordinates(pts[None] - t[:, None], Rn)):
        np.testing.assert_array_equal(c, ref[..., i])


def _sample_one_slerp_per_call(traj, t):
    """The waypoint pose as CartesianTrajectory.sample computed it before sample_many."""
    s = traj.profile.s(t)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([traj.T0[:3, :3], traj.T1[:3, :3]])))
    T = np.eye(4)
    T[:3, :3] = slerp([s]).as_matrix()[0]
    T[:3, 3] = (1 - s) * traj.T0[:3, 3] + s * traj.T1[:3, 3]
    return T


def test_cartesian_waypoints_equal_one_slerp_per_waypoint():
    q0 = np.array([0.1, -1.5, 1.5, -1.5, -1.5, 0.2])
    T0 = forward_kinematics(q0)
    T1 = T0.copy()
    T1[:3, 3] += [0.05, -0.1, -0.15]
    T1[:3, :3] = Rotation.from_rotvec([0.2, 0.1, 0.3]).as_matrix() @ T0[:3, :3]
    traj = plan_linear(T0, T1, 0.25, 0.5)
    times = np.linspace(0.0, traj.duration, 23)
    many = traj.sample_many(times)
    for t, T in zip(times, many):
        np.testing.assert_array_equal(T, _sample_one_slerp_per_call(traj, t))
        np.testing.assert_array_equal(traj.sample(t), T)
    times, qs, reason = cartesian_to_joints(traj, q0, np.eye(4), 0.02)
    assert reason == "" and len(qs) == len(times) > 10
    np.testing.assert_allclose(forward_kinematics(qs[-1]), T1, atol=1e-9)


def test_ik_solutions_still_round_trip():
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, (20, 6)):
        T = forward_kinematics(q)
        sols = ik_solutions(T)
        assert len(sols) and min(np.abs(forward_kinematics(s) - T).max() for s in sols) < 1e-9


def _contact_forces_per_struct(world):
    """robot_contact_forces as a loop over MuJoCo's contact structs (the code it replaced)."""
    import mujoco

    out, f6 = [], np.zeros(6)
    bodies = world.model.geom_bodyid
    for i, c in enumerate(world.data.contact[: world.data.ncon]):
        b1, b2 = int(bodies[c.geom1]), int(bodies[c.geom2])
        if world._robot_body[b1] == world._robot_body[b2]:
            continue
        mujoco.mj_contactForce(world.model, world.data, i, f6)
        robot, other = (b1, b2) if world._robot_body[b1] else (b2, b1)
        out.append((world._body_name[robot], world._body_name[other], abs(float(f6[0]))))
    return out


def test_mujoco_contact_forces_equal_the_per_contact_loop():
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.3, 0.0]
    rig, world = make_sim_rig(RobotWorldConfig(engine="mujoco"), [(5, box_object(), T)])
    goal = np.eye(4)  # base frame: straight down into the table (as test_robot's collision test)
    goal[:3, :3], goal[:3, 3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], [0, 0, -0.05]
    res = rig.arm.move_linear(np.linalg.inv(rig.T_world_base) @ goal, 0.2, 0.5)
    assert not res.completed and "table" in res.collision  # stopped in contact: robot contacts to compare
    forces = world.robot_contact_forces()
    assert forces and forces == _contact_forces_per_struct(world)
    pairs = list(world._contact_pairs())
    bodies = world.model.geom_bodyid
    assert pairs == [(int(bodies[c.geom1]), int(bodies[c.geom2]), float(c.dist))
                     for c in world.data.contact[: world.data.ncon]]
