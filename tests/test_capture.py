"""sim.capture: one camera for the generator, the robot's camera, the trials and the grasp scripts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.capture import D435_IR_SIZE, CaptureConfig, SceneCapture, sensor_config

SIZE = (64, 36)


@pytest.fixture(scope="module")
def scene():
    from sim.scene import make_scene

    return make_scene(3, "isolated", "train")


@pytest.fixture(scope="module")
def T_world_cam():
    from sim.scene import fixed_view

    return fixed_view(0.0, 70.0, 0.6)


def test_bad_configs_name_the_field():
    with pytest.raises(ValueError, match="sensor"):
        CaptureConfig(sensor="stereo")
    with pytest.raises(ValueError, match="quality"):
        CaptureConfig(quality="high")
    with pytest.raises(ValueError, match="transport"):
        CaptureConfig(transport="path")
    with pytest.raises(ValueError, match="ir_size"):
        CaptureConfig(ir_size=(8, 8))
    with pytest.raises(ValueError, match="image_size"):
        CaptureConfig(image_size=(64.5, 36))
    with pytest.raises(ValueError, match="intrinsics"):
        CaptureConfig(intrinsics="kinect")


def test_intrinsics_follow_the_sensor_unless_named():
    from transcg.geometry import D435, L515

    np.testing.assert_allclose(CaptureConfig(sensor="l515", image_size=SIZE).K, L515.scaled_K(*SIZE))
    np.testing.assert_allclose(CaptureConfig(sensor="ideal", image_size=SIZE).K, D435.scaled_K(*SIZE))
    np.testing.assert_allclose(CaptureConfig(sensor="ideal", image_size=SIZE, intrinsics="l515").K, L515.scaled_K(*SIZE))


@pytest.mark.parametrize("quality", ["preview", "default"])
def test_every_user_builds_the_generators_sensor(quality):
    """The trials' backend, the grasp scripts' views and the dataset generator build one sensor
    (up to the references, which only the generator's failure labels need)."""
    from envs.backends.sim import SimBackendConfig
    from sim.generate import GeneratorConfig
    from sim.grasp_views import ViewSource

    size = (320, 180)
    generator = GeneratorConfig(image_size=size, quality=quality)
    for sensor in ("d435", "l515"):
        ours = sensor_config(generator.capture_config(sensor))
        backend = sensor_config(SimBackendConfig(camera=sensor, quality=quality, image_size=size).capture_config())
        views = ViewSource("raw", sensor, size=size, quality=quality).camera.sensor.config
        assert ours.references and not backend.references
        assert dataclasses.replace(backend, references=True) == ours
        assert dataclasses.replace(views, references=True) == ours
    d435 = sensor_config(generator.capture_config("d435"))
    assert d435.ir_size == D435_IR_SIZE == (640, 360) and d435.transport == "photon"
    assert sensor_config(CaptureConfig(sensor="ideal")) is None


def test_a_capture_loads_the_state_once_and_repeats_its_bytes(scene, T_world_cam, monkeypatch):
    import sim.render.renderer as renderer_module

    loads = []
    real = renderer_module.scene_dict
    monkeypatch.setattr(renderer_module, "scene_dict", lambda *a, **k: loads.append(a[-1]) or real(*a, **k))
    config = CaptureConfig(sensor="d435", quality="preview", image_size=SIZE, ir_size=(160, 90), references=True)
    camera = SceneCapture(config)
    a = camera.capture(scene, T_world_cam, seed=7)
    assert loads == [True, False], "one lit load (RGB, ground truth) and one unlit (IR)"
    b = camera.capture(scene, T_world_cam, seed=7)
    assert len(loads) == 2, "the same state is not loaded again"
    assert a.rgb.shape == (36, 64, 3) and a.rgb.dtype == np.uint8
    assert a.depth_m.shape == (36, 64) and a.depth_m.dtype == np.float32 and (a.depth_m > 0).any()
    assert a.references is not None and a.ground_truth.mask.any()
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    # references cost a trace but do not change the depth; a second camera can share the renderer
    plain = SceneCapture(dataclasses.replace(config, references=False), camera.renderer)
    c = plain.capture(scene, T_world_cam, seed=7, rgb=False, ground_truth=False)
    np.testing.assert_array_equal(c.depth_m, a.depth_m)
    assert c.rgb is None and c.ground_truth is None and c.references is None and len(loads) == 2
    frame = a.frame(stamp_s=1.5)
    np.testing.assert_array_equal(frame.extras["depth_gt"], a.ground_truth.depth_m)
    np.testing.assert_allclose(frame.K, config.K)
    assert frame.stamp_s == 1.5


def test_ideal_sensor_and_the_seed_policy(scene, T_world_cam):
    camera = SceneCapture(CaptureConfig(sensor="ideal", quality="preview", image_size=SIZE))
    a = camera.capture(scene, T_world_cam, seed=5)
    np.testing.assert_array_equal(a.depth_m, a.ground_truth.depth_m)
    b = camera.capture(scene, T_world_cam, seed=5 + (1 << 31), ground_truth=False)
    np.testing.assert_array_equal(a.rgb, b.rgb)  # RGB seeds are taken modulo 2**31
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert b.ground_truth is None
    with pytest.raises(ValueError, match="seed"):
        camera.capture(scene, T_world_cam, seed=-1)
    with pytest.raises(ValueError, match="quality"):
        SceneCapture(CaptureConfig(quality="default"), camera.renderer)


def test_grasp_views_speak_the_pipelines_depth_sources(scene, T_world_cam):
    from sim.grasp_views import ViewSource

    gt, instance, mask = ViewSource("gt", size=SIZE).render(scene, T_world_cam, seed=1)
    raw, _, _ = ViewSource("raw", "ideal", size=SIZE).render(scene, T_world_cam, seed=1)
    np.testing.assert_array_equal(gt, raw)
    assert instance.shape == gt.shape and mask.any() and (instance[mask] > 0).any()
    with pytest.raises(ValueError, match="raw"):
        ViewSource("stereo")
    with pytest.raises(ValueError, match="d435"):
        ViewSource("raw", "tof")


def test_ir_points_reach_drjit_aligned_and_unchanged():
    """The D435 transport hands Dr.Jit 64-byte-aligned columns (one compiled kernel whatever the
    address numpy chose) with the same values."""
    from sim.mitsuba_setup import ensure_variant
    from sim.jit import aligned, dr_index, to_dr_points

    mi = ensure_variant()
    rng = np.random.default_rng(0)
    for n in (1, 7, 1001):
        x = rng.standard_normal(n + 1).astype(np.float32)[1:]  # a view at an odd address
        y = aligned(x)
        assert y.ctypes.data % 64 == 0 and y.dtype == np.float32 and np.array_equal(x, y)
    idx = np.arange(1, 8)[1:]  # int64, as np.nonzero gives
    assert np.array_equal(np.asarray(dr_index(mi, idx)), idx)
    p = rng.standard_normal((33, 3))
    P = to_dr_points(mi, p)
    np.testing.assert_array_equal(np.stack([np.asarray(P.x), np.asarray(P.y), np.asarray(P.z)], 1),
                                  p.astype(np.float32))


def _moved(scene, dx_m: float = 0.0, yaw_rad: float = 0.0):
    """``scene`` with its first object shifted by dx_m along x and turned by yaw_rad about its z."""
    first = scene.objects[0]
    T = np.array(first.T_world_obj, dtype=np.float64)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T[0, 3] += dx_m
    return dataclasses.replace(scene, objects=(dataclasses.replace(first, T_world_obj=T), *scene.objects[1:]))


def test_scene_motion_bounds_every_object_point(scene):
    from sim.capture import scene_motion_m

    def radius(_):
        return 0.1

    assert scene_motion_m(scene, scene, radius) == 0.0
    assert scene_motion_m(scene, _moved(scene, dx_m=2e-5), radius) == pytest.approx(2e-5, abs=1e-12)
    # a turn of θ moves a point at 0.1 m from the origin by at most 2·0.1·sin(θ/2)
    assert scene_motion_m(scene, _moved(scene, yaw_rad=1e-3), radius) == pytest.approx(1e-4, rel=1e-5)
    assert scene_motion_m(scene, dataclasses.replace(scene, objects=scene.objects[1:]), radius) == np.inf
    table = dataclasses.replace(scene.table, height_m=scene.table.height_m + 0.01)
    assert scene_motion_m(scene, dataclasses.replace(scene, table=table), radius) == np.inf


@pytest.mark.parametrize("sensor", ["d435", "l515"])
def test_a_still_scene_keeps_its_renders_and_draws_new_noise(scene, T_world_cam, sensor):
    config = CaptureConfig(sensor=sensor, quality="preview", image_size=SIZE, ir_size=(160, 90), reuse_still_m=1e-4)
    camera = SceneCapture(config)
    first = camera.capture(scene, T_world_cam, seed=7)
    again = camera.capture(_moved(scene, dx_m=5e-5), T_world_cam, seed=8)
    assert not first.reused and again.reused and set(again.timings_s) == {"sensor"}
    np.testing.assert_array_equal(again.rgb, first.rgb)
    np.testing.assert_array_equal(again.ground_truth.depth_m, first.ground_truth.depth_m)
    both = (first.depth_m > 0) & (again.depth_m > 0)
    assert both.mean() > 0.5 and not np.array_equal(first.depth_m, again.depth_m)  # new noise, the same scene
    assert np.median(np.abs(first.depth_m[both] - again.depth_m[both])) < 0.01
    # the reread is a function of the seed: a fresh camera over the same two states repeats it
    twin = SceneCapture(config)
    twin.capture(scene, T_world_cam, seed=7)
    np.testing.assert_array_equal(twin.capture(_moved(scene, dx_m=5e-5), T_world_cam, seed=8).depth_m, again.depth_m)
    # moved beyond the tolerance, from another pose, or without reuse: rendered anew
    assert not camera.capture(_moved(scene, dx_m=2e-4), T_world_cam, seed=9).reused
    shifted = T_world_cam.copy()
    shifted[0, 3] += 1e-3
    assert not camera.capture(_moved(scene, dx_m=2e-4), shifted, seed=9).reused
    plain = SceneCapture(dataclasses.replace(config, reuse_still_m=None), camera.renderer)
    plain.capture(scene, T_world_cam, seed=7)
    assert not plain.capture(scene, T_world_cam, seed=8).reused
    camera.capture(scene, T_world_cam, seed=7)
    camera.forget()  # a new episode: the next capture renders
    assert not camera.capture(scene, T_world_cam, seed=7).reused


def test_a_reused_capture_renders_what_it_lacked_and_owns_its_arrays(scene, T_world_cam):
    camera = SceneCapture(CaptureConfig(sensor="ideal", quality="preview", image_size=SIZE, reuse_still_m=1e-4))
    first = camera.capture(scene, T_world_cam, seed=7, rgb=False)
    again = camera.capture(scene, T_world_cam, seed=8)
    assert first.rgb is None and again.reused and "rgb" in again.timings_s and again.rgb.any()
    kept = again.rgb.copy(), again.depth_m.copy()
    again.rgb[:] = 0  # a caller drawing on its frame, or editing the depth, edits its own copy
    again.depth_m[:] = -1.0
    last = camera.capture(scene, T_world_cam, seed=9)
    assert last.reused and "rgb" not in last.timings_s
    np.testing.assert_array_equal(last.rgb, kept[0])
    np.testing.assert_array_equal(last.depth_m, kept[1])


def test_a_new_episode_at_the_same_seed_repeats_its_first_frame():
    """SimBackend.reset forgets the kept renders: a D435 reread of the last episode's state
    would draw its noise differently from the capture of a fresh episode."""
    from envs.backends.sim import SimBackend, SimBackendConfig

    backend = SimBackend(SimBackendConfig(camera="d435", image_size=(160, 90), num_objects=1, render_rgb=False))
    backend.reset(5)
    first = backend.capture()
    backend.reset(5)
    np.testing.assert_array_equal(backend.capture().depth_m, first.depth_m)


def test_reuse_needs_a_distance_and_a_reread_needs_a_signal():
    from sim.sensors import ActiveStereoSensor, SensorOutput, StereoConfig

    for bad in (-1e-4, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="reuse_still_m"):
            CaptureConfig(reuse_still_m=bad)
    with pytest.raises(ValueError, match="reread needs"):
        ActiveStereoSensor(StereoConfig(ir_size=(160, 90))).reread(SensorOutput(np.zeros((36, 64), np.float32)),
                                                                  np.eye(3), SIZE, 0)
    from sim.sensors import TimeOfFlightSensor, ToFConfig

    flat = np.ones(64 * 36)
    with pytest.raises(ValueError, match="previous capture is 64×36"):
        TimeOfFlightSensor(ToFConfig()).reread(SensorOutput(np.zeros((36, 64), np.float32), signal=(flat, flat)),
                                               np.eye(3), (36, 64), 0)


def test_capture_rgb_grid_is_checked_against_the_image():
    assert CaptureConfig(rgb_grid=(320, 240)).rgb_grid == (320, 240)
    with pytest.raises(ValueError, match="grid"):
        CaptureConfig(image_size=(160, 90), rgb_grid=(320, 240))
