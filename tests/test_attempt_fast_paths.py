"""The attempt's faster code paths give bit-for-bit the values of the straightforward computation.

Each test writes the reference (the code these paths replaced: ``np.einsum``, a Slerp per
waypoint, a Python loop over MuJoCo's contact structs) and asserts exact equality, so a change
that moved a single rounding would fail here before it moved a trial's outcome.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from grasping.robot_model import UR_DH, UR_DH_ALPHA, _dh, _wrap, forward_kinematics, ik_solutions, ik_solutions_many
from transcg.geometry import invert_pose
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


def _ik_one_pose(T, model="ur5e"):
    """ik_solutions as one pose's scalar closed form (the code ik_solutions_many replaced)."""
    clip1 = lambda v: min(max(v, -1.0), 1.0)  # noqa: E731
    d, a = (np.asarray(v) for v in UR_DH[model])
    d1, _, _, d4, d5, d6 = d
    a2, a3 = a[1], a[2]
    p05 = T @ np.array([0.0, 0.0, -d6, 1.0])
    r = np.hypot(p05[0], p05[1])
    if r < abs(d4) + 1e-9:
        return np.zeros((0, 6))
    out, T60 = [], invert_pose(T)
    for s1 in (1.0, -1.0):
        th1 = np.arctan2(p05[1], p05[0]) + s1 * np.arccos(d4 / r) + np.pi / 2
        c5 = (T[0, 3] * np.sin(th1) - T[1, 3] * np.cos(th1) - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        for s5 in (1.0, -1.0):
            th5 = s5 * np.arccos(clip1(c5))
            s5v = np.sin(th5)
            th6 = 0.0 if abs(s5v) < 1e-9 else np.arctan2(
                (-T60[1, 0] * np.sin(th1) + T60[1, 1] * np.cos(th1)) / s5v,
                (T60[0, 0] * np.sin(th1) - T60[0, 1] * np.cos(th1)) / s5v)
            T14 = (invert_pose(_dh(th1, d1, 0.0, UR_DH_ALPHA[0])) @ T
                   @ invert_pose(_dh(th5, d5, 0.0, UR_DH_ALPHA[4]) @ _dh(th6, d6, 0.0, UR_DH_ALPHA[5])))
            p13 = T14 @ np.array([0.0, -d4, 0.0, 1.0]) - np.array([0.0, 0.0, 0.0, 1.0])
            n13 = np.linalg.norm(p13[:3])
            c3 = (n13 ** 2 - a2 ** 2 - a3 ** 2) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            for s3 in (1.0, -1.0):
                th3 = s3 * np.arccos(clip1(c3))
                th2 = -np.arctan2(p13[1], -p13[0]) + np.arcsin(clip1(a3 * np.sin(th3) / n13))
                T34 = invert_pose(_dh(th2, 0.0, a2, 0.0) @ _dh(th3, 0.0, a3, 0.0)) @ T14
                out.append([th1, th2, th3, np.arctan2(T34[1, 0], T34[0, 0]), th5, th6])
    return _wrap(np.array(out)) if out else np.zeros((0, 6))


def test_ik_of_many_poses_equals_the_scalar_closed_form_bit_for_bit():
    rng = np.random.default_rng(4)
    qs = rng.uniform(-3, 3, (400, 6))
    qs[::5, 4] = 0.0  # singular wrists: theta6 free
    Ts = np.stack([forward_kinematics(q) for q in qs])
    Ts[::7, :3, 3] *= 3.0  # out of reach
    Ts[3::7, :3, 3] *= 1e-3  # at the base axis
    many = ik_solutions_many(Ts)
    assert sum(len(m) == 0 for m in many) >= 50 and max(len(m) for m in many) == 8
    for T, sols in zip(Ts, many):
        ref = _ik_one_pose(T)
        assert sols.shape == ref.shape
        np.testing.assert_array_equal(sols, ref)
        np.testing.assert_array_equal(ik_solutions(T), ref)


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


def _contact_run_full_width(y, gap_m):
    """contact_run over all K sorted columns (the code the head-only version replaced)."""
    order = np.argsort(y, axis=-1)
    s = np.take_along_axis(y, order, axis=-1)
    finite = np.isfinite(s)
    pad = np.full(s.shape[:-1] + (1,), np.inf)
    with np.errstate(invalid="ignore"):
        gap_after = np.concatenate([s[..., 1:], pad], axis=-1) - s
        gap_before = s - np.concatenate([-pad, s[..., :-1]], axis=-1)
    hi_end = finite & (s >= 0) & (gap_after >= gap_m)
    lo_end = finite & (s <= 0) & (gap_before >= gap_m)
    hi_pos = np.minimum(np.where(hi_end, np.arange(s.shape[-1]), s.shape[-1]).min(axis=-1), s.shape[-1] - 1)
    lo_pos = np.maximum(np.where(lo_end, np.arange(s.shape[-1]), -1).max(axis=-1), 0)
    take = lambda i: np.take_along_axis(order, i[..., None], axis=-1)[..., 0]  # noqa: E731
    return take(lo_pos), take(hi_pos)


def test_contact_run_equals_the_full_width_run():
    from grasping.baseline import contact_run

    rng = np.random.default_rng(4)
    y = rng.uniform(-0.06, 0.06, (40, 6, 64))
    y[rng.random(y.shape) < 0.8] = np.inf  # most neighbours outside the closing region
    y[..., 0] = 0.0  # the sampled point itself
    y[3] = np.inf  # rows with no point at all,
    y[5, :, 0], y[5, :, 1:] = -0.01, np.inf  # with no point at y >= 0 (no high end: an ignored point),
    y[6, :, :40] = rng.uniform(-0.01, 0.01, (6, 40))  # and with 40 of 64 inside (fewer columns)
    lo, hi = contact_run(y, 0.012)
    lo_ref, hi_ref = _contact_run_full_width(y, 0.012)
    np.testing.assert_array_equal(lo, lo_ref)
    np.testing.assert_array_equal(hi, hi_ref)
    assert np.all(y[0][np.arange(6), lo[0]] <= 0) and np.all(y[0][np.arange(6), hi[0]] >= 0)


def test_waypoints_interpolated_at_all_times_equal_one_time_each():
    from sim.physics.motion import interpolate_waypoints

    rng = np.random.default_rng(5)
    times = np.linspace(0.0, 1.3, 66)
    qs = np.cumsum(rng.normal(size=(66, 6)) * 0.01, axis=0)
    ts = np.minimum(np.arange(1, 2000) * 0.002, 1.3)  # the arm's per-step times, then the hold
    many = interpolate_waypoints(times, qs, ts)
    assert many.shape == (len(ts), 6)
    for t, q in zip(ts[::7], many[::7]):
        ref = np.array([np.interp(float(t), times, qs[:, j]) for j in range(6)])
        np.testing.assert_array_equal(q, ref)
        np.testing.assert_array_equal(interpolate_waypoints(times, qs, float(t)), ref)
    np.testing.assert_array_equal(many[-1], qs[-1])
