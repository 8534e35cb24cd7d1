"""UR5e + 2F-85 in MuJoCo and pybullet: IK, motion limits, gripper, grasps, creep, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from grasping.device_protocols import Arm, Gripper, Tracker
from grasping.execute import execute_grasp
from grasping.grasp_group import Grasp
from sim.sim_devices import SimTracker, make_sim_rig
from grasping.robot_model import UR_JOINT_MAX_RAD, UR_JOINT_MIN_RAD, forward_kinematics, solve_ik

UR5E_LOWER, UR5E_UPPER = np.asarray(UR_JOINT_MIN_RAD), np.asarray(UR_JOINT_MAX_RAD)
from sim.physics.motion import TrapezoidProfile, plan_joint, plan_linear
from sim.physics.primitives import box_object, glass_object
from sim.physics.robot_config import RobotWorldConfig
from transcg.geometry import rotation_angle_deg

ENGINES = ("mujoco", "pybullet")
R_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach -z, close y


def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _rig(engine, obj, T_world_obj=None, **tracker):
    T = np.eye(4) if T_world_obj is None else T_world_obj
    return make_sim_rig(RobotWorldConfig(engine=engine), [(5, obj, T)], tracker_kwargs=tracker)


# ------------------------------------------------------------------------------------ IK
def test_ik_round_trip_random_reachable_poses():
    rng = np.random.default_rng(0)
    worst_mm, worst_deg = 0.0, 0.0
    for _ in range(300):
        q = rng.uniform(UR5E_LOWER / 2, UR5E_UPPER / 2)
        T = forward_kinematics(q)
        sol = solve_ik(T, q + rng.normal(0, 0.1, 6))
        assert sol.reachable, sol.reason
        T_back = forward_kinematics(sol.q)
        worst_mm = max(worst_mm, 1000 * np.linalg.norm(T_back[:3, 3] - T[:3, 3]))
        worst_deg = max(worst_deg, rotation_angle_deg(T_back[:3, :3], T[:3, :3]))
        assert np.all(sol.q >= UR5E_LOWER) and np.all(sol.q <= UR5E_UPPER)
    assert worst_mm < 1.0 and worst_deg < 0.1


def test_ik_picks_solution_nearest_current_joints():
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, -0.4])
    sol = solve_ik(forward_kinematics(q), q + 0.01)
    np.testing.assert_allclose(sol.q, q, atol=1e-7)
    shifted = q.copy()
    shifted[5] += 2 * np.pi  # the same pose, wrist 3 one turn further
    sol = solve_ik(forward_kinematics(q), shifted + 0.01)
    np.testing.assert_allclose(sol.q, shifted, atol=1e-7)


def test_ik_reports_unreachable_poses():
    far = _pose(np.eye(3), [1.5, 0.0, 0.3])
    assert not solve_ik(far, np.zeros(6)).reachable
    assert "reach" in solve_ik(far, np.zeros(6)).reason
    inside_column = _pose(np.eye(3), [0.0, 0.0, 0.3])  # wrist centre on the base axis
    assert not solve_ik(inside_column, np.zeros(6)).reachable
    # Reachable only with the elbow beyond its +-pi limit: none left.
    q = np.array([0.1, -1.0, 1.0, -1.0, 1.0, 0.0])
    narrow = solve_ik(forward_kinematics(q), q, lower=np.full(6, -0.05), upper=np.full(6, 0.05))
    assert not narrow.reachable and "limits" in narrow.reason


# ------------------------------------------------------------------------------------ motion
def test_trapezoid_respects_speed_and_acceleration():
    for dist, vmax, amax in ((0.5, 0.25, 0.5), (0.01, 1.0, 0.5), (2.0, 1.0, 4.0)):
        prof = TrapezoidProfile(dist, vmax, amax)
        t = np.linspace(0, prof.duration, 4001)
        x = np.array([prof.s(ti) for ti in t]) * dist
        v = np.gradient(x, t)
        a = np.gradient(v, t)
        assert x[0] == 0 and x[-1] == pytest.approx(dist)
        assert v.max() <= vmax * 1.001
        assert np.percentile(np.abs(a), 99) <= amax * 1.01


def test_plan_joint_and_linear_durations_follow_caps():
    traj = plan_joint(np.zeros(6), np.array([1.0, 0, 0, 0, 0, -0.5]), 1.0, 2.0)
    assert traj.duration == pytest.approx(1.5)  # 0.5 s ramps + 0.5 s flat
    np.testing.assert_allclose(traj.sample(traj.duration), [1.0, 0, 0, 0, 0, -0.5])
    with pytest.raises(ValueError, match="outside the limits"):
        plan_joint(np.zeros(6), np.array([0, 0, 4.0, 0, 0, 0]), 1.0, 1.0)
    lin = plan_linear(_pose(R_DOWN, [0, 0, 0]), _pose(R_DOWN, [0.5, 0, 0]), 0.25, 0.5)
    assert lin.duration == pytest.approx(2.5)
    np.testing.assert_allclose(lin.sample(1.25)[:3, 3], [0.25, 0, 0], atol=1e-12)


# ------------------------------------------------------------------------------------ engines
@pytest.mark.parametrize("engine", ENGINES)
def test_devices_implement_protocols(engine):
    rig, world = _rig(engine, box_object())
    assert isinstance(rig.arm, Arm) and isinstance(rig.gripper, Gripper)
    assert isinstance(rig.tracker, Tracker)
    T_world_tcp = rig.T_world_base @ rig.arm.tcp_pose()
    np.testing.assert_allclose(T_world_tcp[:3, 3], [0.0, 0.0, 0.35], atol=1e-3)
    np.testing.assert_allclose(world.T_world_tcp(), T_world_tcp, atol=2e-3)
    # The TCP's y axis is the physical closing direction; its origin lies between the pad tips.
    left, right = world.pad_positions()
    closing = (left - right) / np.linalg.norm(left - right)
    assert abs(closing @ T_world_tcp[:3, 1]) > 0.999
    np.testing.assert_allclose((left + right) / 2 + 0.01875 * T_world_tcp[:3, 0],
                               T_world_tcp[:3, 3], atol=1e-3)


def _close_on_box(engine):
    rig, world = _rig(engine, box_object())
    base_world = np.linalg.inv(rig.T_world_base)
    open_width = rig.gripper.open()
    assert rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, 0.12]), 0.3, 0.6).completed
    res = rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, 0.02]), 0.1, 0.5)
    assert res.completed and res.collision is None, res
    return rig, world, open_width, rig.gripper.close(40.0, 0.1)


@pytest.mark.parametrize("engine", ENGINES)
def test_gripper_opens_to_85mm_and_closes_on_40mm_box(engine):
    rig, world, open_width, closed = _close_on_box(engine)
    assert 0.084 <= open_width <= 0.0865
    assert closed == pytest.approx(0.040, abs=0.002)
    assert rig.gripper.is_holding()
    empty_rig, _ = _rig(engine, box_object(), _pose(np.eye(3), [0.3, 0.3, 0.0]))
    assert empty_rig.gripper.close(40.0, 0.15) < 0.003 and not empty_rig.gripper.is_holding()


@pytest.mark.parametrize("engine", ENGINES)
def test_held_box_creeps_less_than_2mm_during_half_metre_move(engine):
    rig, world, _, _ = _close_on_box(engine)
    base_world = np.linalg.inv(rig.T_world_base)
    assert rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, 0.17]), 0.1, 0.5).completed
    T_tcp_obj0 = np.linalg.inv(world.T_world_tcp()) @ world.object_pose(5)
    res = rig.arm.move_linear(base_world @ _pose(R_DOWN, [0.3, 0.4, 0.17]), 0.5, 1.0)
    assert res.completed and res.collision is None, res
    moved = np.linalg.norm(world.T_world_tcp()[:3, 3] - [0, 0, 0.17])
    T_tcp_obj1 = np.linalg.inv(world.T_world_tcp()) @ world.object_pose(5)
    assert moved == pytest.approx(0.5, abs=2e-3)
    assert np.linalg.norm(T_tcp_obj1[:3, 3] - T_tcp_obj0[:3, 3]) < 0.002


@pytest.mark.parametrize("engine", ENGINES)
def test_top_down_grasp_lifts_box_and_holds(engine):
    rig, world = _rig(engine, box_object())
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02))
    assert out.success and out.kind == "success", out
    assert out.object_id == 5
    assert world.object_pose(5)[2, 3] > 0.13  # lifted 15 cm from the table
    assert 0.037 < out.details["final_width_m"] < 0.043
    assert world.simulator_warnings() == {}


@pytest.mark.parametrize("engine", ENGINES)
def test_top_down_grasp_lifts_glass_cylinder_by_rim(engine):
    glass = glass_object()
    rig, world = _rig(engine, glass)
    rim = [0.0, 0.035 - 0.0015, glass.size_m[2]]
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, rim), 0.02, 0.02))
    assert out.success, out
    assert world.object_pose(5)[2, 3] > 0.13
    left, right = world.finger_contacts()
    assert 5 in left and 5 in right


@pytest.mark.parametrize("engine", ENGINES)
def test_motion_into_table_reports_collision(engine):
    rig, world = _rig(engine, box_object(), _pose(np.eye(3), [0.3, 0.3, 0.0]))
    base_world = np.linalg.inv(rig.T_world_base)
    res = rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, -0.05]), 0.2, 0.5)
    assert not res.completed and res.collision is not None and "table" in res.collision
    far = rig.arm.move_linear(base_world @ _pose(R_DOWN, [1.0, 0, 0.2]), 0.2, 0.5)
    assert not far.completed and far.collision is None and "unreachable" in far.message


@pytest.mark.parametrize("engine", ENGINES)
def test_empty_close_and_unreachable_outcomes(engine):
    rig, world = _rig(engine, box_object())
    empty = execute_grasp(rig, Grasp(_pose(R_DOWN, [0.15, 0.1, 0.04]), 0.05, 0.02))
    assert empty.kind == "empty" and not empty.success
    far = execute_grasp(rig, Grasp(_pose(R_DOWN, [1.2, 0.0, 0.04]), 0.05, 0.02))
    assert far.kind == "unreachable"


@pytest.mark.parametrize("engine", ENGINES)
def test_finger_pad_brushing_the_target_on_approach_passes(engine):
    # The TCP 16 mm off the 40 mm box's centre: with the 70 mm preshape the left pad's inner face
    # (-19 mm) slides down the box face (-20 mm); a contact stop on touch would end the attempt.
    rig, world = _rig(engine, box_object())
    rig.arm.set_target(5)
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0, 0.016, 0.04]), 0.05, 0.02))
    assert out.success and out.object_id == 5, out
    assert "g_left_inner_finger_pad <-> obj5" in out.details["contacts"]
    assert 0 < out.details["peak_force_n"] < 150


@pytest.mark.parametrize("engine", ENGINES)
def test_pushing_a_neighbour_over_stops_the_motion(engine):
    tall = box_object((0.03, 0.03, 0.15))  # tips over at 11 degrees
    rig, world = make_sim_rig(RobotWorldConfig(engine=engine),
                              [(5, box_object(), np.eye(4)), (6, tall, _pose(np.eye(3), [0.0, 0.12, 0.0]))])
    rig.arm.set_target(5)
    base_world = np.linalg.inv(rig.T_world_base)
    assert rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, 0.12]), 0.2, 0.5).completed
    res = rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0.25, 0.12]), 0.2, 0.5)
    assert not res.completed and "obj6" in res.collision and "object pushed" in res.message
    assert res.peak_force_n < 150  # light glassware: the push, not the force, stops it
    assert np.degrees(np.arccos(world.object_pose(6)[2, 2])) < 15  # stopped before it fell
    alone, _ = _rig(engine, box_object())
    base_world = np.linalg.inv(alone.T_world_base)
    alone.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0, 0.12]), 0.2, 0.5)
    assert alone.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0.25, 0.12]), 0.2, 0.5).completed


@pytest.mark.parametrize("engine", ENGINES)
def test_pressing_down_on_a_neighbour_is_a_force_stop(engine):
    # The right pad (y = +35 to +42 mm) lands squarely on top of an 8 cm box beside the target:
    # the force, not a push, stops it.
    obstacle = box_object((0.04, 0.04, 0.08))
    rig, world = make_sim_rig(RobotWorldConfig(engine=engine),
                              [(5, box_object(), np.eye(4)),
                               (6, obstacle, _pose(np.eye(3), [0.0, 0.045, 0.0]))])
    rig.arm.set_target(5)
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02))
    assert out.kind == "collision" and out.details["stage"] == "approach"
    assert "obj6" in out.details["collision"] and "contact force" in out.details["motion"]
    assert out.details["peak_force_n"] > 150


@pytest.mark.parametrize("engine", ENGINES)
def test_heavy_slippery_box_slips_out_during_lift(engine):
    from grasping.execute import ExecuteConfig

    heavy = box_object(density_kg_m3=20000.0, friction=0.2)  # 1.28 kg, 2 x 0.2 x 20 N < 12.6 N
    rig, world = _rig(engine, heavy)
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02),
                        config=ExecuteConfig(force_n=20.0))
    assert out.kind == "slipped" and out.details["stage"] == "lift"
    assert world.object_pose(5)[2, 3] < 0.01


@pytest.mark.parametrize("engine", ENGINES)
def test_same_seed_same_outcome(engine):
    results = []
    for _ in range(2):
        rig, world = _rig(engine, box_object(), noise_m=1e-3, dropout=0.3, seed=3)
        out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0.005, -0.004, 0.04]), 0.05, 0.015))
        tracked = {k: v.T_tracker_marker for k, v in rig.tracker.poses().items()}
        results.append((out.kind, out.details["final_width_m"], world.object_pose(5), tracked))
    (k0, w0, p0, t0), (k1, w1, p1, t1) = results
    assert k0 == k1 == "success" and w0 == w1
    np.testing.assert_array_equal(p0, p1)
    assert t0.keys() == t1.keys() and all(np.array_equal(t0[k], t1[k]) for k in t0)


def test_tracker_noise_and_dropouts():
    rig, world = _rig("mujoco", box_object(), _pose(np.eye(3), [0.1, 0.2, 0.0]))
    T_world_tracker = _pose(np.eye(3), [0.0, 0.0, 1.0])
    exact = SimTracker(world, T_world_tracker, noise_m=0.0, noise_rad=0.0).poses()
    np.testing.assert_allclose(exact[5].T_tracker_marker[:3, 3], [0.1, 0.2, -1.0], atol=1e-3)
    assert exact[5].error_m == 0.0
    noisy = SimTracker(world, T_world_tracker, noise_m=0.01, dropout=0.5, seed=1)
    readings = [noisy.poses() for _ in range(200)]
    seen = [r[5] for r in readings if 5 in r]
    assert 60 < len(seen) < 140
    spread = np.std([s.T_tracker_marker[:3, 3] for s in seen], axis=0)
    np.testing.assert_allclose(spread, 0.01, rtol=0.3)
    with pytest.raises(ValueError, match="dropout"):
        SimTracker(world, dropout=1.0)


def test_sim_camera_renders_current_physics_pose():
    pytest.importorskip("mitsuba")
    from sim.capture import CaptureConfig, SceneCapture
    from sim.objects import targets
    from sim.render import RenderConfig, Renderer
    from sim.scene import PlacedObject, Scene
    from sim.sim_camera import make_scene_rig
    from transcg.geometry import look_at

    spec = targets()[0]
    scene = Scene(seed=-1, scene_type="isolated", split="train",
                  objects=(PlacedObject(spec.id, _pose(np.eye(3), [0.05, 0.0, 0.0]), 1, spec.name),))
    T_wc = look_at(np.array([0.4, 0.0, 0.4]), np.array([0.0, 0.0, 0.03]))
    capture = SceneCapture(CaptureConfig(sensor="ideal", quality="preview", image_size=(80, 45)),
                           Renderer(RenderConfig(quality="preview", spp=2)))
    rig, world = make_scene_rig(scene, capture=capture, T_world_cam=T_wc)
    world.step(50)
    frame = rig.camera.capture()
    assert frame.rgb.shape == (45, 80, 3) and frame.rgb.dtype == np.uint8
    np.testing.assert_array_equal(frame.depth_m, frame.extras["depth_gt"])  # the ideal sensor
    np.testing.assert_allclose(frame.K, capture.config.K)
    assert frame.depth_m.dtype == np.float32 and frame.extras["mask"].any()
    np.testing.assert_allclose(frame.extras["poses_cam"][spec.id],
                               np.linalg.inv(T_wc) @ world.object_pose(1), atol=1e-9)
    np.testing.assert_allclose(rig.camera.T_world_cam(), T_wc)


LIBRARY_GRASPS = [("tumbler_highball", "rim"), ("beaker_250ml", "rim"), ("jar_spice", "body"),
                  ("tumbler_shot", "body"), ("bottle_water_pet", "body")]


def _library_grasp(engine, name, mode):
    from sim.objects import get_object

    spec = get_object(name)
    rig, world = _rig(engine, spec)
    height = spec.size_m[2]
    if mode == "rim":
        grasp = Grasp(_pose(R_DOWN, [0.0, spec.size_m[1] / 2 - 0.002, height]), 0.02, 0.02)
    else:
        grasp = Grasp(_pose(R_DOWN, [0.0, 0.0, height]), spec.size_m[1], 0.03)
    return execute_grasp(rig, grasp), world


@pytest.mark.parametrize("engine", ENGINES)
def test_library_tumbler_rim_grasp(engine):
    out, world = _library_grasp(engine, "tumbler_highball", "rim")
    assert out.success and out.object_id == 5, out
    assert world.object_pose(5)[2, 3] > 0.13


@pytest.mark.slow
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("name, mode", LIBRARY_GRASPS[1:])
def test_library_object_grasps(engine, name, mode):
    out, world = _library_grasp(engine, name, mode)
    assert out.success, out
    assert world.object_pose(5)[2, 3] > 0.12


@pytest.mark.parametrize("engine", ENGINES)
def test_remove_object_after_grasp_and_motion_caps(engine):
    rig, world = _rig(engine, box_object())
    out = execute_grasp(rig, Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02))
    assert out.success
    world.remove_object(5)
    world.step(10)
    assert world.object_ids == () and not rig.gripper.is_holding()
    with pytest.raises(KeyError):
        world.object_pose(5)
    with pytest.raises(ValueError, match="speed_rps"):
        rig.arm.move_joints(rig.arm.joint_positions(), speed_rps=10.0)
    with pytest.raises(ValueError, match="speed_mps"):
        rig.arm.move_linear(rig.arm.tcp_pose(), speed_mps=2.0)
    with pytest.raises(ValueError, match="force_n"):
        rig.gripper.close(force_n=5.0, speed_mps=0.1)


def test_wrist_camera_follows_tcp():
    from sim.sim_camera import SimCamera

    rig, world = _rig("mujoco", box_object())
    mount = _pose(np.eye(3), [0.0, 0.0, -0.05])
    cam = SimCamera(world, scene=None, capture=None, T_tcp_cam=mount)
    before = cam.T_world_cam()
    rig.arm.move_linear(np.linalg.inv(rig.T_world_base) @ _pose(R_DOWN, [0.1, 0.0, 0.3]), 0.3, 0.6)
    np.testing.assert_allclose(cam.T_world_cam(), world.T_world_tcp() @ mount, atol=1e-12)
    assert np.linalg.norm(cam.T_world_cam()[:3, 3] - before[:3, 3]) > 0.09
    with pytest.raises(ValueError, match="exactly one"):
        SimCamera(world, None, None)
    with pytest.raises(RuntimeError, match="no SceneCapture"):
        cam.capture()


@pytest.mark.parametrize("engine", ENGINES)
def test_guarded_retry_reaches_a_box_that_the_grasp_stops_short_of(engine):
    """A grasp planned 2.5 cm above the 40 mm box's top (a depth error towards the camera) closes on
    air; with a guarded retry of 6 cm it opens, descends until the pads touch the table, backs off and
    grasps the box. A grasp at the right depth is executed as without the option."""
    from grasping.execute import ExecuteConfig

    short = Grasp(_pose(R_DOWN, [0, 0, 0.085]), 0.05, 0.02)
    plain = execute_grasp(_rig(engine, box_object())[0], short, ExecuteConfig(min_width_m=0.0))
    assert plain.kind == "empty" and "retry" not in plain.details
    retry = ExecuteConfig(min_width_m=0.0, guarded_retry_m=0.06)
    rig, world = _rig(engine, box_object())
    out = execute_grasp(rig, short, retry)
    assert out.success and out.object_id == 5, out
    assert out.details["retry"].startswith("stopped at contact")
    assert world.object_pose(5)[2, 3] > 0.13
    right = execute_grasp(_rig(engine, box_object())[0], Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02), retry)
    assert right.success and "retry" not in right.details, right


@pytest.mark.parametrize("engine", ENGINES)
def test_guarded_approach_closes_where_a_grasp_planned_too_deep_meets_the_table(engine):
    """A grasp planned 3 cm too deep on the 40 mm box (a depth error away from the camera) pushes the
    pads into the table until the protective stop; with a guarded approach at 20 N the arm stops at
    the first contact, backs off and grasps the box. A grasp at the right depth touches nothing on
    the way and is executed as without the option."""
    from grasping.execute import ExecuteConfig

    deep = Grasp(_pose(R_DOWN, [0, 0, 0.01]), 0.05, 0.02)
    plain = execute_grasp(_rig(engine, box_object())[0], deep, ExecuteConfig(min_width_m=0.0))
    assert plain.kind == "collision" and plain.details["stage"] == "approach", plain
    guarded = ExecuteConfig(min_width_m=0.0, guarded_approach_n=20.0)
    rig, world = _rig(engine, box_object())
    out = execute_grasp(rig, deep, guarded)
    assert out.success and out.object_id == 5, out
    assert out.details["approach"].startswith("stopped at contact")
    assert world.object_pose(5)[2, 3] > 0.13
    right = execute_grasp(_rig(engine, box_object())[0], Grasp(_pose(R_DOWN, [0, 0, 0.04]), 0.05, 0.02), guarded)
    assert right.success and not right.details["approach"].startswith("stopped"), right


@pytest.mark.parametrize("engine", ENGINES)
def test_guarded_recenter_moves_a_grasp_whose_finger_landed_on_the_box(engine):
    """A grasp of the 40 mm box planned 3 cm off its centre along the closing axis (y) and 3 cm too
    deep: with the fingers open to 7 cm, the -y finger lands on the box's top while the other
    passes beside it. The guarded approach alone stops there and closes on air; with
    ``guarded_recenter_m`` 3 cm the arm backs up, moves 3 cm towards the touching finger, approaches
    again, meets the table and grasps the box. A grasp that stops on both fingers closes as before."""
    from grasping.execute import ExecuteConfig

    off = Grasp(_pose(R_DOWN, [0, 0.03, 0.01]), 0.05, 0.02)
    guarded = ExecuteConfig(min_width_m=0.0, guarded_approach_n=20.0)
    plain = execute_grasp(_rig(engine, box_object())[0], off, guarded)
    assert plain.kind == "empty" and plain.details["approach"].startswith("stopped at contact"), plain
    # the touching pad's tip is recorded on the box's top face (z = 40 mm, |y| < 20 mm), for a planner's next try
    x, y, z = plain.details["touch_world"]
    assert abs(z - 0.04) < 0.005 and abs(y) < 0.02 and abs(x) < 0.02, plain.details["touch_world"]
    recenter = ExecuteConfig(min_width_m=0.0, guarded_approach_n=20.0, guarded_recenter_m=0.03)
    rig, world = _rig(engine, box_object())
    out = execute_grasp(rig, off, recenter)
    assert out.success and out.object_id == 5, out
    assert out.details["approach"].count("stopped at contact") == 2, out.details["approach"]
    assert world.object_pose(5)[2, 3] > 0.13
    centred = execute_grasp(_rig(engine, box_object())[0], Grasp(_pose(R_DOWN, [0, 0, 0.01]), 0.05, 0.02), recenter)
    assert centred.success and centred.details["approach"].count("stopped at contact") == 1, centred
    assert "touch_world" not in centred.details  # both pads met the table: no one-sided touch
    with pytest.raises(ValueError, match="guarded_recenter_m"):
        ExecuteConfig(guarded_recenter_m=0.03)  # needs the guarded approach
    with pytest.raises(ValueError, match="guarded_recenter_m"):
        ExecuteConfig(guarded_approach_n=20.0, guarded_recenter_m=0.2)


@pytest.mark.parametrize("sleep", [True, False])
def test_a_box_at_rest_sleeps_in_place_and_wakes_when_pushed(sleep):
    """MuJoCo's island sleep (``RobotWorldConfig.sleep_at_rest``): a settled box sleeps and stays
    exactly where it is, while the robot stays awake; the gripper pushing it wakes it and moves it."""
    import dataclasses

    config = dataclasses.replace(RobotWorldConfig(engine="mujoco"), sleep_at_rest=sleep)
    rig, world = make_sim_rig(config, [(5, box_object(), np.eye(4))], stop_on_collision=False)
    world.step(500)  # 1 s: settled
    before = world.object_pose(5)
    world.step(500)
    assert world.data.ntree_awake == (1 if sleep else 2)  # the robot's tree never sleeps
    if sleep:
        assert np.array_equal(world.object_pose(5), before)
    base_world = np.linalg.inv(rig.T_world_base)
    assert rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, -0.08, 0.03]), 0.2, 0.5).completed
    rig.arm.move_linear(base_world @ _pose(R_DOWN, [0, 0.02, 0.03]), 0.05, 0.5)
    assert world.object_pose(5)[1, 3] - before[1, 3] > 0.01  # pushed along +y


def test_a_cell_compiled_again_with_moved_objects_is_the_cached_model_reposed():
    """The robot world compiles a cell once per set of bodies (``_compiled_model``): a world of the
    same objects elsewhere is the cached model with the poses written in and its constants derived
    again, bit for bit a fresh compile's, and it steps the same; another set of bodies compiles."""
    import mujoco

    from sim.physics import mujoco_robot
    from sim.physics.mujoco_robot import MujocoRobotWorld

    config = RobotWorldConfig(engine="mujoco")
    box, glass = box_object(), glass_object()
    first = [(5, box, _pose(np.eye(3), [0.0, 0.0, 0.0])), (6, glass, _pose(np.eye(3), [0.1, 0.05, 0.0]))]
    c, s = np.cos(0.7), np.sin(0.7)
    moved = [(5, box, _pose([[c, -s, 0], [s, c, 0], [0, 0, 1]], [0.03, -0.02, 0.0])),
             (6, glass, _pose(np.eye(3), [0.12, 0.09, 0.0]))]
    MujocoRobotWorld(config, first)
    mujoco_robot._LAST_COMPILED.clear()
    fresh = MujocoRobotWorld(config, moved)  # compiled, and cached
    MujocoRobotWorld(config, first)  # the cache at the first poses again
    reused = MujocoRobotWorld(config, moved)
    assert mujoco_robot._LAST_COMPILED[0][1] is not reused.model
    arrays = [n for n in dir(fresh.model) if isinstance(getattr(fresh.model, n), np.ndarray)]
    assert len(arrays) > 100
    differ = [n for n in arrays if not np.array_equal(getattr(fresh.model, n), getattr(reused.model, n), equal_nan=True)]
    assert differ == []
    for world in (fresh, reused):
        world.set_gripper_target(0.8, 0.5)  # a run-time change of the model stays in its copy
        world.step(300)
    assert np.array_equal(fresh.data.qpos, reused.data.qpos)
    assert mujoco_robot._LAST_COMPILED[0][1].actuator_forcerange[reused._grip_act][1] == 1.0
    other = MujocoRobotWorld(config, moved[:1])
    assert other.model.nbody == fresh.model.nbody - 1
    assert mujoco.mj_name2id(other.model, mujoco.mjtObj.mjOBJ_BODY, "obj6") == -1
    body = mujoco.mj_name2id(other.model, mujoco.mjtObj.mjOBJ_BODY, "obj5")
    heavier = MujocoRobotWorld(config, [(5, box_object(density_kg_m3=2000.0), moved[0][2])])
    assert heavier.model.body_mass[body] == pytest.approx(4 * other.model.body_mass[body])
