"""Depth corrected by touch (grasping.touch): known geometry with known answers."""

import numpy as np
import pytest

from grasping.touch import TouchConfig, touch_corrected

K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
H, W = 120, 160
TABLE_M = 0.70  # a camera looking straight down (world z up) at a table 0.70 m below


def _looking_down() -> np.ndarray:
    """T_world_cam 0.70 m above the world origin, optical axis down (camera y = world -y)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = TABLE_M
    return T


def _scene(behind_m: float = 0.05):
    """Raw depth: the table, with a 20×20-pixel hole where a glass stands (top 0.10 m high, so
    0.60 m from the camera); completed depth: the hole filled ``behind_m`` too deep."""
    raw = np.full((H, W), TABLE_M, np.float32)
    raw[50:70, 70:90] = 0.0
    completed = raw.copy()
    completed[50:70, 70:90] = 0.60 + behind_m
    return raw, completed


def _pixel_point(u: float, v: float, z: float) -> np.ndarray:
    """The world point at camera depth ``z`` on the ray of pixel (u, v)."""
    p_cam = np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, 1.0])
    return (_looking_down() @ p_cam)[:3]


def test_a_touch_on_the_glass_moves_its_invented_depth_onto_the_touch_and_nothing_else():
    raw, completed = _scene(behind_m=0.05)
    out = touch_corrected(completed, raw, K, _looking_down(), [_pixel_point(80, 60, 0.60)])
    np.testing.assert_allclose(out[50:70, 70:90], 0.60, atol=1e-6)
    outside = np.ones((H, W), bool)
    outside[50:70, 70:90] = False
    np.testing.assert_array_equal(out[outside], completed[outside])
    assert out.dtype == np.float32 and out is not completed


def test_the_heights_under_the_touch_are_stretched_so_the_foot_stays_on_the_table():
    """A completed glass whose heights run from 2 to 5 cm across its rows (a wall flattened, as
    the network's regression to the mean makes it), touched at its top at 10 cm: every height is
    doubled along its ray, so the lowest row rises to 4 cm, not by the top's 5 cm."""
    raw, completed = _scene()
    heights = np.linspace(0.02, 0.05, 20, dtype=np.float32)[:, None]
    completed[50:70, 70:90] = TABLE_M - heights
    out = touch_corrected(completed, raw, K, _looking_down(), [_pixel_point(80, 69, TABLE_M - 0.10)],
                          TouchConfig(window_px=0))  # the touch's own pixel (by default, the median of 13×13)
    np.testing.assert_allclose(TABLE_M - out[50:70, 70:90], 2 * np.broadcast_to(heights, (20, 20)), atol=1e-6)



def test_no_pixel_moves_more_than_max_shift_m_nor_behind_the_camera():
    """A region whose heights run from 2 cm (at the touch) to 25 cm, touched at 6 cm: the stretch
    factor 3 would move the 25 cm pixel 0.50 m, past the camera; every pixel moves at most 0.2 m."""
    raw, completed = _scene()
    heights = np.linspace(0.25, 0.02, 20, dtype=np.float32)[:, None]
    completed[50:70, 70:90] = TABLE_M - heights
    out = touch_corrected(completed, raw, K, _looking_down(), [_pixel_point(80, 69, TABLE_M - 0.06)],
                          TouchConfig(window_px=0))
    moved = completed[50:70, 70:90] - out[50:70, 70:90]
    assert moved.max() <= 0.2 + 1e-6 and moved.min() >= 0 and out.min() > 0
    np.testing.assert_allclose(TABLE_M - out[69, 70:90], 0.06, atol=1e-6)  # the touch's row reaches the touch
    np.testing.assert_allclose(moved[0], 0.2, atol=1e-6)  # the tallest row is capped


def test_touches_that_correct_nothing_leave_the_depth_alone():
    raw, completed = _scene(behind_m=0.05)
    T = _looking_down()
    for touch in ([_pixel_point(20, 20, TABLE_M)],  # on the table: the sensor's own depth
                  [_pixel_point(80, 60, 0.66)],  # behind the invented surface
                  [_pixel_point(80, 60, 0.648)],  # 2 mm in front: within min_shift_m
                  [_pixel_point(80, 60, 0.30)],  # 0.35 m off: more than max_shift_m
                  [np.array([0.0, 0.0, 1.0])],  # above the camera
                  np.zeros((0, 3))):
        np.testing.assert_array_equal(touch_corrected(completed, raw, K, T, touch), completed)


def test_the_region_stops_at_the_radius_around_the_touch():
    raw, completed = _scene(behind_m=0.05)
    raw[50:70, 20:140] = 0.0  # one long invented strip, 0.24 m long at the table
    completed[50:70, 20:140] = 0.65
    out = touch_corrected(completed, raw, K, _looking_down(), [_pixel_point(80, 60, 0.60)],
                          TouchConfig(radius_m=0.04))
    moved = np.abs(out - completed) > 1e-6
    cols = np.nonzero(moved.any(axis=0))[0]
    # 0.04 m at the invented surface (0.65 m) is 0.04 / 0.65 · 300 ≈ 18.5 px either side of u = 80
    assert 61 <= cols.min() <= 62 and 98 <= cols.max() <= 99
    assert moved[50:70].any() and not moved[:50].any() and not moved[70:].any()


def test_bad_input_raises():
    raw, completed = _scene()
    with pytest.raises(ValueError, match="raw_m"):
        touch_corrected(completed, raw[:10], K, _looking_down(), [])
    with pytest.raises(ValueError, match="finite"):
        touch_corrected(completed, raw, K, _looking_down(), [[np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match="min_shift_m"):
        TouchConfig(max_shift_m=0.0)
    with pytest.raises(ValueError, match="min_height_m"):
        TouchConfig(min_height_m=0.0)


def test_the_pipeline_keeps_touches_for_one_experiment_and_corrects_its_depth_with_them():
    from grasping.device_protocols import Frame
    from grasping.grasp_group import Grasp
    from grasping.pipeline import GraspPipeline, PipelineConfig

    raw, completed = _scene(behind_m=0.05)
    frame = Frame(None, raw, K, _looking_down(), 0.0, {})
    pipeline = GraspPipeline(PipelineConfig(depth="raw", touch_max_m=0.2))
    pipeline.depth_source = lambda f, seed: completed  # stands in for a completion network

    grasp = Grasp(np.eye(4), 0.04, 0.02)
    pipeline.report(grasp, False, touch_world=_pixel_point(80, 60, 0.60))
    pipeline.grasps(frame)
    np.testing.assert_allclose(pipeline.last["depth_m"][50:70, 70:90], 0.60, atol=1e-6)
    off = GraspPipeline(PipelineConfig(depth="raw"))
    off.depth_source = pipeline.depth_source
    off.report(grasp, False, touch_world=_pixel_point(80, 60, 0.60))
    off.grasps(frame)
    np.testing.assert_array_equal(off.last["depth_m"], completed)  # touch_max_m None: off
    pipeline.reseed(1)
    assert pipeline.touches == []
    with pytest.raises(ValueError, match="min_shift_m"):
        PipelineConfig(touch_max_m=0.0)
