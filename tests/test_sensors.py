"""Behavioural tests of sim.sensors on small known Mitsuba scenes (camera at the origin looking +x)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.mitsuba_setup import ensure_variant
from sim.sensors import (ActiveStereoSensor, FailureCode, StereoConfig, TimeOfFlightSensor, ToFConfig,
                         failure_labels, labels_from_references, make_dot_pattern, trace_references)
from sim.sensors import demo_scenes as ds
from sim.sensors.reproject import reproject_depth
from sim.sensors.tof import strongest_per_beam
from sim.sensors.tracing import fresnel_dielectric
from transcg.geometry import D435, L515, intrinsic_matrix, make_pose

T_CAM = ds.T_WORLD_CAM  # at the origin, looking along world +x
SIZE = (160, 90)


# ---------------------------------------------------------------- scene helpers (over sim.sensors.demo_scenes)
_diffuse, _glass, _scene = ds.diffuse, ds.glass, ds.load


def _wall(mi, x, r=0.7, yaw_deg=0.0):
    return ds.wall(x, albedo=r, yaw_deg=yaw_deg)


def _box(mi, c, half):
    return ds.box(c, half)


@pytest.fixture(scope="module")
def mi():
    return ensure_variant()


@pytest.fixture(scope="module")
def opaque_scene(mi):
    return _scene(wall=_wall(mi, 1.2), near=_box(mi, (0.45, -0.12, 0.0), (0.03, 0.07, 0.07)),
                  mid=_box(mi, (0.8, 0.2, 0.02), (0.05, 0.1, 0.1)))


@pytest.fixture(scope="module")
def glass_scene(mi):
    return _scene(wall=_wall(mi, 1.0), ball={"type": "sphere", "center": [0.6, 0, 0], "radius": 0.09, "bsdf": _glass()},
                  box=_box(mi, (0.7, 0.3, 0.0), (0.05, 0.06, 0.06)))


@pytest.fixture(scope="module")
def pane_scene(mi):
    pane = {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0.6, 0, 0]).scale([0.003, 0.4, 0.4]),
            "bsdf": _glass()}
    return _scene(wall=_wall(mi, 1.0), pane=pane)


def _K(cam=D435, size=SIZE):
    return cam.scaled_K(*size)


def _interior(mask, px=2):
    """Mask eroded by ``px`` pixels (away from occlusion edges)."""
    import cv2
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)


# ---------------------------------------------------------------- unit tests
def test_pattern_is_seeded_and_dotted():
    a = make_dot_pattern((320, 200), seed=3)
    b = make_dot_pattern((320, 200), seed=3)
    c = make_dot_pattern((320, 200), seed=4)
    assert a.image.tobytes() == b.image.tobytes()
    assert not np.array_equal(a.image, c.image)
    assert a.image.dtype == np.float32 and 0.0 <= a.image.min() and a.image.max() <= 1.0
    lit = (a.image > 0.3).mean()
    assert 0.03 < lit < 0.4  # sparse bright dots on a dark background


def test_box_prefilter_integrates_the_pixel_footprint():
    from sim.sensors.pattern import DotPattern, box_prefilter

    image = np.zeros((9, 9), np.float32)
    image[4, 4] = 1.0
    K = intrinsic_matrix(5.0, 5.0, 4.0, 4.0)
    three = box_prefilter(DotPattern(image, K), 3.0).image
    assert np.allclose(three[3:6, 3:6], 1 / 9) and three.sum() == pytest.approx(1.0)
    half = box_prefilter(DotPattern(image, K), 2.0).image  # half-weight taps at ±1
    assert half[4, 4] == pytest.approx(0.25) and half[4, 5] == pytest.approx(0.125) and half[3, 3] == pytest.approx(1 / 16)
    assert box_prefilter(DotPattern(image, K), 1.0).image is image


def test_fresnel_known_values():
    assert fresnel_dielectric(np.array([1.0]), np.array([1.5]))[0] == pytest.approx(0.04, abs=1e-6)
    assert fresnel_dielectric(np.array([0.1]), np.array([1 / 1.5]))[0] == 1.0  # total internal reflection
    grazing = fresnel_dielectric(np.array([0.01]), np.array([1.5]))[0]
    assert grazing > 0.9


def test_strongest_return_per_beam():
    # beam 0: three returns, the strongest (0.7) wins; beam 1: a tie, the first return's range;
    # beam 2: no return; beam 3: one return of strength 0.
    beam = np.array([0, 1, 0, 3, 1, 0])
    strength = np.array([0.2, 0.5, 0.7, 0.0, 0.5, 0.1])
    rng_m = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    s, r = strongest_per_beam(beam, strength, rng_m, 4)
    np.testing.assert_array_equal(s, [0.7, 0.5, 0.0, 0.0])
    np.testing.assert_array_equal(r, [3.0, 2.0, 0.0, 4.0])


def test_reproject_plane_round_trip():
    K = intrinsic_matrix(200.0, 200.0, 79.5, 44.5)
    depth = np.full((90, 160), 0.8, np.float32)
    same = reproject_depth(depth, K, np.eye(4), K, (160, 90))
    assert np.allclose(same, 0.8, atol=1e-5)
    shifted = reproject_depth(depth, K, make_pose(np.eye(3), np.array([0.015, 0, 0])), K, (160, 90))
    inner = shifted[:, 10:]  # the 15 mm shift uncovers a thin band at the image border
    assert np.allclose(inner, 0.8, atol=1e-4) and (inner > 0).all()
    up = reproject_depth(depth, K, np.eye(4), K * np.array([[2, 1, 2], [1, 2, 2], [1, 1, 1]]), (320, 180))
    assert (up[2:-2, 2:-2] > 0).all()  # a finer destination grid gets no holes


def test_failure_labels_rules():
    gt = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]], np.float32)
    raw = np.array([[1.005, 0.0, 1.30, 1.6, 0.7, 0.5]], np.float32)
    through = np.array([[0, 0, 1.3, 0, 0, 0]], np.float32)
    refl = np.array([[0, 0, 0, 1.6, 0, 0]], np.float32)
    lab = failure_labels(raw, gt, through_m=through, reflected_m=refl)
    assert lab.dtype == np.uint8
    assert lab.tolist() == [[FailureCode.CORRECT, FailureCode.MISSING, FailureCode.SEEN_THROUGH,
                             FailureCode.REFLECTION, FailureCode.OTHER_ERROR, FailureCode.NO_GROUND_TRUTH]]
    with pytest.raises(ValueError, match="one shape"):
        failure_labels(raw, gt[:, :3])
    with pytest.raises(ValueError, match="finite"):
        failure_labels(np.full_like(gt, np.nan), gt)


def test_config_and_argument_errors(opaque_scene):
    with pytest.raises(ValueError, match="spp"):
        StereoConfig(spp=3)
    with pytest.raises(ValueError, match="transport"):
        StereoConfig(transport="path")
    with pytest.raises(ValueError, match="num_disparities"):
        StereoConfig(num_disparities=50)
    with pytest.raises(ValueError, match="max_range_m"):
        ToFConfig(min_range_m=2.0, max_range_m=1.0)
    tof = TimeOfFlightSensor()
    with pytest.raises(ValueError, match="K must"):
        tof.capture(opaque_scene, T_CAM, np.eye(2), SIZE, 0)
    with pytest.raises(ValueError, match="seed"):
        tof.capture(opaque_scene, T_CAM, _K(), SIZE, -1)
    with pytest.raises(TypeError, match="mitsuba Scene"):
        tof.capture("scene.xml", T_CAM, _K(), SIZE, 0)


def test_references_are_z_depth(mi):
    scene = _scene(wall=_wall(mi, 1.0))
    refs = trace_references(scene, T_CAM, _K(), SIZE)
    assert np.allclose(refs.first_m, 1.0, atol=1e-4)  # z along the optical axis, not ray distance
    assert not refs.transparent.any() and (refs.behind_m == 0).all()


# ---------------------------------------------------------------- active stereo
@pytest.fixture(scope="module")
def stereo_opaque(opaque_scene):
    return ActiveStereoSensor(StereoConfig()).capture(opaque_scene, T_CAM, _K(), SIZE, seed=1)


def test_stereo_opaque_accuracy(stereo_opaque):
    out = stereo_opaque
    d, gt = out.depth_m, out.references.first_m
    assert d.dtype == np.float32 and d.shape == (SIZE[1], SIZE[0]) and np.isfinite(d).all()
    for z in (0.42, 0.75, 1.2):  # front faces of the two boxes and the wall
        region = _interior(np.abs(gt - z) < 0.002, px=3)
        assert region.sum() > 30, z
        valid = d[region] > 0
        assert 1.0 - valid.mean() < 0.05, f"missing at {z} m"
        med = np.median(np.abs(d[region][valid] - gt[region][valid]))
        assert med < 0.01 * z, f"median error {med:.4f} m at {z} m"


@pytest.fixture(scope="module")
def stereo_glass(glass_scene):
    return ActiveStereoSensor(StereoConfig()).capture(glass_scene, T_CAM, _K(), SIZE, seed=2)


def test_stereo_fails_on_glass(stereo_glass):
    out = stereo_glass
    refs = out.references
    mask = refs.transparent
    assert mask.sum() > 200
    err = np.abs(out.depth_m - refs.first_m)
    failed = (out.depth_m == 0) | (err > 0.01)
    assert failed[mask].mean() > 0.6
    labels = labels_from_references(out.depth_m, refs)
    opaque = _interior(~mask & (refs.first_m > 0), px=3)
    assert (labels[opaque] == FailureCode.CORRECT).mean() > 0.8  # the rest: noise > 1 cm at 1 m
    assert (labels[mask] == FailureCode.CORRECT).mean() < 0.3
    # the pattern seen through the glass must reach the camera (not a black disc)
    ir = out.ir_left.astype(float)
    assert ir.std() > 10


def test_stereo_straight_variant_runs_and_fails_on_glass(glass_scene):
    cfg = StereoConfig(transport="straight", ir_size=(320, 180), spp=1, references=True)
    out = ActiveStereoSensor(cfg).capture(glass_scene, T_CAM, _K(), SIZE, seed=0)
    mask = out.references.transparent
    failed = (out.depth_m == 0) | (np.abs(out.depth_m - out.references.first_m) > 0.01)
    assert failed[mask].mean() > 0.5
    assert "photons" not in out.timings_s


def test_stereo_noise_grows_like_z_squared(mi):
    cfg = StereoConfig(ir_size=(320, 180), spp=1, references=False)
    sensor = ActiveStereoSensor(cfg)
    zs = np.array([0.5, 0.7, 1.0, 1.4])
    sig = []
    for i, z in enumerate(zs):
        out = sensor.capture(_scene(wall=_wall(mi, z)), T_CAM, _K(), SIZE, seed=10 + i)
        d = out.depth_m[20:70, 30:130]
        d = d[d > 0]
        sig.append(1.4826 * np.median(np.abs(d - np.median(d))))
    slope = np.polyfit(np.log(zs), np.log(sig), 1)[0]
    assert 1.5 < slope < 2.7, (slope, sig)


def test_stereo_same_seed_same_bytes(glass_scene):
    cfg = StereoConfig(ir_size=(160, 96), spp=1, references=False)
    a = ActiveStereoSensor(cfg).capture(glass_scene, T_CAM, _K(), SIZE, seed=5)
    b = ActiveStereoSensor(cfg).capture(glass_scene, T_CAM, _K(), SIZE, seed=5)
    c = ActiveStereoSensor(cfg).capture(glass_scene, T_CAM, _K(), SIZE, seed=6)
    assert a.depth_m.tobytes() == b.depth_m.tobytes() and a.ir_left.tobytes() == b.ir_left.tobytes()
    assert not np.array_equal(a.ir_left, c.ir_left)


# ---------------------------------------------------------------- time of flight
def test_tof_pane_reports_the_wall(pane_scene):
    out = TimeOfFlightSensor().capture(pane_scene, T_CAM, _K(L515), SIZE, seed=0)
    mask = _interior(out.references.transparent)
    assert mask.sum() > 1000
    d = out.depth_m[mask]
    assert (d > 0).mean() > 0.95
    assert abs(np.median(d) - 1.0) < 0.01  # the wall behind, displaced by the glass by a few mm
    assert np.median(d) > 1.0  # the optical path through the 6 mm pane is longer
    labels = labels_from_references(out.depth_m, out.references)
    assert (labels[mask] == FailureCode.SEEN_THROUGH).mean() > 0.9


def test_tof_opaque_and_glass(opaque_scene, glass_scene):
    tof = TimeOfFlightSensor()
    out = tof.capture(opaque_scene, T_CAM, _K(L515), SIZE, seed=0)
    gt = out.references.first_m
    inner = _interior(gt > 0, px=2)
    err = np.abs(out.depth_m - gt)[inner & (out.depth_m > 0)]
    assert (out.depth_m[inner] == 0).mean() < 0.02 and np.median(err) < 0.005
    g = tof.capture(glass_scene, T_CAM, _K(L515), SIZE, seed=0)
    m = g.references.transparent
    wrong = (g.depth_m == 0) | (np.abs(g.depth_m - g.references.first_m) > 0.01)
    assert wrong[m].mean() > 0.8


def _incidence_cos(yaw_deg, K, size):
    """|cos| of the incidence angle of each pixel ray on a wall of :func:`_wall` turned by ``yaw_deg``."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True) @ T_CAM[:3, :3].T
    yaw = np.radians(yaw_deg)
    return np.abs(d @ np.array([-np.cos(yaw), -np.sin(yaw), 0.0]))


@pytest.mark.parametrize("case", ["grazing", "dark", "out_of_range"])
def test_tof_no_return(mi, case):
    """No return at > 86° incidence, on a 0.5 % albedo wall, or beyond max range; returns otherwise."""
    K = _K(L515)
    bad = {"grazing": (_wall(mi, 1.0, yaw_deg=88.0), 9.0), "dark": (_wall(mi, 1.0, r=0.005), 9.0),
           "out_of_range": (_wall(mi, 2.5, r=0.9), 2.0)}[case]
    good = {"grazing": (_wall(mi, 1.0, yaw_deg=30.0), 9.0), "dark": (_wall(mi, 1.0, r=0.05), 9.0),
            "out_of_range": (_wall(mi, 2.5, r=0.9), 3.0)}[case]
    region = np.zeros((SIZE[1], SIZE[0]), bool)
    region[35:55, 74:86] = True
    for (wall, max_range), expect_return in ((bad, False), (good, True)):
        out = TimeOfFlightSensor(ToFConfig(max_range_m=max_range)).capture(
            _scene(wall=wall), T_CAM, K, SIZE, seed=0)
        if case == "grazing":
            yaw = 88.0 if not expect_return else 30.0
            region = (out.references.first_m > 0) & (_incidence_cos(yaw, K, SIZE) < np.cos(np.radians(86.0)))
            if expect_return:
                region = (out.references.first_m > 0) & (_incidence_cos(yaw, K, SIZE) > np.cos(np.radians(60.0)))
        assert region.sum() > 20 and (out.references.first_m[region] > 0).all()
        returned = (out.depth_m[region] > 0).mean()
        assert returned > 0.95 if expect_return else returned < 0.05, (case, expect_return, returned)


def test_tof_noise_grows_with_range(mi):
    sig = []
    for z in (0.5, 1.0, 2.0):
        out = TimeOfFlightSensor().capture(_scene(wall=_wall(mi, z)), T_CAM, _K(L515), SIZE, seed=1)
        resid = (out.depth_m - out.references.first_m)[30:60, 60:100]
        sig.append(resid.std())
    assert sig[0] < sig[1] < sig[2]
    assert 2.5 < sig[2] / sig[0] < 6.5  # shot-noise limited: ∝ 1/√strength ∝ z at a fixed albedo (4×)


def test_tof_mixed_pixels_and_determinism(mi):
    scene = _scene(wall=_wall(mi, 1.0), box=_box(mi, (0.5, 0.0, 0.0), (0.02, 0.1013, 0.1013)))
    a = TimeOfFlightSensor().capture(scene, T_CAM, _K(L515), SIZE, seed=3)
    b = TimeOfFlightSensor().capture(scene, T_CAM, _K(L515), SIZE, seed=3)
    assert a.depth_m.tobytes() == b.depth_m.tobytes()
    d = a.depth_m
    between = (d > 0.52) & (d < 0.95)  # neither the box face (0.48 m) nor the wall (1.0 m)
    assert 0 < between.sum() < 0.05 * d.size


# ---------------------------------------------------------------- light transport
def test_photon_pass_conserves_flux_through_a_pane(mi):
    """Behind a clear pane the photon irradiance is (1 − F)² ≈ 0.92 of the unobstructed 1/d² law."""
    from sim.sensors.ir_transport import Projector, photon_pass
    from sim.sensors.pattern import DotPattern

    pane = {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0.5, 0, 0]).scale([0.003, 0.4, 0.4]),
            "bsdf": _glass()}
    scene = _scene(wall=_wall(mi, 1.0), pane=pane)
    pattern = DotPattern(np.ones((120, 120), np.float32), intrinsic_matrix(100.0, 100.0, 59.5, 59.5))
    texels, n_ph = photon_pass(scene, Projector(T_CAM, pattern), 16, 0.01, np.random.default_rng(0))
    assert n_ph == 120 * 120 * 16  # every lit pixel's first hit is the pane
    yz = np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 21), np.linspace(-0.1, 0.1, 21)), -1).reshape(-1, 2)
    p = np.column_stack([np.full(len(yz), 1.0), yz])
    n = np.tile([-1.0, 0.0, 0.0], (len(p), 1))
    expected = 1.0 / np.linalg.norm(p, axis=1) ** 3  # I·cos/d² with I = 1 W/sr
    ratio = texels.lookup(p, n).mean() / expected.mean()
    assert 0.89 < ratio < 0.95, ratio


def test_stereo_sees_the_reflection_in_a_mirror(mi):
    """A 45° mirror before the camera: the pattern reaches the side wall only via the mirror."""
    mirror = {"type": "rectangle", "bsdf": {"type": "conductor"},
              "to_world": mi.ScalarTransform4f().translate([0.6, 0, 0]).rotate([0, 0, 1], -45).rotate([0, 1, 0], -90).scale(0.25)}
    side = {"type": "rectangle", "bsdf": _diffuse(0.7),
            "to_world": mi.ScalarTransform4f().translate([0.6, 0.5, 0]).rotate([1, 0, 0], 90).scale(2.0)}
    scene = _scene(mirror=mirror, side=side)
    out = ActiveStereoSensor(StereoConfig()).capture(scene, T_CAM, _K(), SIZE, seed=0)
    refs = out.references
    seen = _interior(refs.reflected_m > 0, px=3)
    assert seen.sum() > 300
    assert abs(np.median(refs.reflected_m[seen]) - 1.1) < 0.1  # 0.6 m to the mirror + 0.5 m to the wall
    labels = labels_from_references(out.depth_m, refs)
    photon_refl = (labels[seen] == FailureCode.REFLECTION).mean()
    assert photon_refl > 0.7
    # the straight-line variant cannot carry the pattern via the mirror: far fewer reflection pixels
    cheap = ActiveStereoSensor(StereoConfig(transport="straight", ir_size=(320, 180))).capture(
        scene, T_CAM, _K(), SIZE, seed=0)
    cheap_refl = (labels_from_references(cheap.depth_m, cheap.references)[seen] == FailureCode.REFLECTION).mean()
    assert photon_refl > cheap_refl + 0.2, (photon_refl, cheap_refl)


@pytest.mark.slow
def test_sensors_on_a_generated_cluttered_scene():
    """End to end on a settled scene of sim.scene rendered by sim.render (ground truth from the renderer)."""
    from sim.render import RenderConfig, Renderer
    from sim.scene import make_scene, viewpoint_trajectory

    scene = make_scene(3, scene_type="cluttered", split="train")
    T = viewpoint_trajectory(8)[0]
    renderer = Renderer(RenderConfig(quality="preview"))
    mi_scene = renderer.mitsuba_scene(scene, include_lights=False)
    size = (320, 180)
    for sensor, cam in ((ActiveStereoSensor(StereoConfig(ir_size=(320, 180))), D435), (TimeOfFlightSensor(), L515)):
        K = cam.scaled_K(*size)
        gt = renderer.render_ground_truth(scene, T, K, size)
        out = sensor.capture(mi_scene, T, K, size, seed=0)
        g, d = gt.depth_m, out.depth_m
        agree = np.abs(out.references.first_m - g)[g > 0] < 0.01  # our tracer agrees with the renderer
        assert agree.mean() > 0.98, agree.mean()
        opaque = _interior(~gt.mask & (g > 0) & (g < 1.5), px=2)
        ok = opaque & (d > 0)
        assert (d[opaque] == 0).mean() < 0.1
        assert np.median(np.abs(d[ok] - g[ok]) / g[ok]) < 0.01
        failed = (d == 0) | (np.abs(d - g) > 0.01)
        assert failed[gt.mask].mean() > 0.5


def test_nothing_in_view_gives_no_depth():
    """An empty scene: the IR images hold only read noise, and neither sensor invents depth."""
    scene = _scene()
    stereo = ActiveStereoSensor(StereoConfig(ir_size=(160, 96))).capture(scene, T_CAM, _K(), SIZE, seed=0)
    tof = TimeOfFlightSensor().capture(scene, T_CAM, _K(L515), SIZE, seed=0)
    assert (stereo.depth_m == 0).all() and (tof.depth_m == 0).all()
    assert (labels_from_references(stereo.depth_m, stereo.references) == FailureCode.NO_GROUND_TRUTH).all()


def test_subpixel_refinement_recovers_a_fractional_disparity_plane():
    """A textured plane whose disparity rises 12.2 -> 19.4 px down the image (a table seen from
    above): the refinement finds each row's fractional disparity, which SGBM's 1/16 px steps
    and pixel locking miss, on rows whose disparities share no band as well as on rows that do."""
    import cv2

    from sim.sensors.stereo import refine_subpixel

    rng = np.random.default_rng(4)
    sensor = ActiveStereoSensor(StereoConfig())
    first = sensor.config.disparities  # SGBM matches no column left of its disparity range
    height, width, pad = 120, first + 150, 40
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (height, width + pad)).astype(np.float32), (0, 0), 1.2)
    truth = 12.2 + 0.06 * np.arange(height)
    x = np.arange(width + pad, dtype=np.float64)
    left = texture[:, :width]
    right = np.stack([np.interp(np.arange(width) + d, x, row) for d, row in zip(truth, texture)])  # R(u - d) = L(u)
    left, right = (np.clip(np.round(img), 0, 255).astype(np.uint8) for img in (left, right))
    sgbm = sensor.matcher.compute(left, right).astype(np.float32) / 16.0
    refined = refine_subpixel(left, right, sgbm, sensor.config.block_size)
    inner = (slice(10, height - 10), slice(first, width - 10))
    ok = sgbm[inner] > 0
    assert ok.mean() > 0.9
    err_sgbm = np.abs(sgbm[inner] - truth[10:height - 10, None])[ok]
    err_refined = np.abs(refined[inner] - truth[10:height - 10, None])[ok]
    assert np.median(err_refined) < 0.06 and np.median(err_refined) < 0.5 * np.median(err_sgbm)  # 0.044 vs 0.137 px
    assert np.array_equal(refined[sgbm <= 0], sgbm[sgbm <= 0])  # invalid pixels unchanged


def _refine_on_whole_images(left, right, disp, block_size):
    """The refinement's quadratic on whole images for every k (the slow reference: no bands)."""
    import cv2

    valid = disp > 0
    L, R = left.astype(np.float32), right.astype(np.float32)
    k0 = np.floor(np.where(valid, disp, 0.0)).astype(np.int32)
    best_d, best_cost, box = disp.copy(), np.full(disp.shape, np.inf, np.float32), (block_size, block_size)
    shifted = lambda k: np.concatenate([np.repeat(R[:, :1], k, 1), R[:, :R.shape[1] - k]], 1)  # noqa: E731
    for k in range(max(int(k0[valid].min()) - 1, 0), int(k0[valid].max()) + 1):
        a, b = L - shifted(k), shifted(k) - shifted(k + 1)
        saa, sab, sbb = (cv2.boxFilter(x, -1, box, normalize=False) for x in (a * a, a * b, b * b))
        f = np.clip(-sab / np.maximum(sbb, 1e-6), 0.0, 1.0)
        cost = saa + 2.0 * f * sab + f * f * sbb
        take = valid & ((k0 == k) | (k0 - 1 == k)) & (cost < best_cost)
        best_cost, best_d = np.where(take, cost, best_cost), np.where(take, k + f, best_d)
    return best_d.astype(np.float32)


def test_subpixel_refinement_on_row_bands_equals_the_whole_image_sums():
    """An object a few rows tall at a disparity no other row has: its band is filtered alone, and
    the window sums on its rows (half a block reaching into the rows around it) are the whole
    image's, to the bit."""
    from sim.sensors.stereo import refine_subpixel

    rng = np.random.default_rng(5)
    left = rng.integers(0, 256, (60, 120), dtype=np.uint8)
    right = rng.integers(0, 256, (60, 120), dtype=np.uint8)
    disp = np.full((60, 120), 12.4, np.float32)
    disp[20:25, 30:70] = 31.7  # the object's band: rows 20-24 only
    disp[40:42, 10:20] = -1.0  # invalid pixels
    disp[0, :5] = 2.3  # a band at the image's border
    np.testing.assert_array_equal(refine_subpixel(left, right, disp, 7), _refine_on_whole_images(left, right, disp, 7))
