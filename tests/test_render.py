"""Tests of sim.render: camera model, exact ground truth on known geometry, refraction, determinism."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_dilation

from sim.mitsuba_setup import ensure_variant
from sim.objects import Material
from sim.render import GroundTruth, RenderConfig, Renderer, linear_to_srgb8
from sim.render.camera import sensor_dict
from sim.scene import Light, PlacedObject, Scene, TableCover, fixed_view
from transcg.geometry import D435, L515, intrinsic_matrix, look_at, make_pose, project

GLASS = Material("dielectric", ior=1.5)
WHITE = Material("diffuse", tint=(0.9, 0.9, 0.9))


@dataclass(frozen=True, eq=False)
class _Obj:
    """A stand-in object spec: any trimesh with a material (the renderer's duck type)."""

    id: int
    tri: trimesh.Trimesh
    material: Material
    kind: str = "target"

    def mesh(self):
        return self.tri


def _sphere(radius=0.05, subdiv=5):
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    return m.apply_translation([0, 0, radius])  # bottom centre at the origin


def _scene(objects=(), cover=TableCover("checker", (0.9, 0.9, 0.9), (0.05, 0.05, 0.05), 0.04),
           lights=(Light("rect", (0.3, 0.2, 1.4), (0, 0, 0), 0.8, (12.0, 12.0, 12.0)),)):
    return Scene(seed=-1, scene_type="isolated", split="train", objects=tuple(objects), cover=cover,
                 lights=lights)


def _placed(object_id, xyz, instance=None):
    return PlacedObject(object_id, make_pose(np.eye(3), xyz), instance or object_id)


def test_sensor_rays_go_through_pixel_centres_of_K():
    """Mitsuba's perspective sensor reproduces the pinhole K (fx = fy), principal point included."""
    mi = ensure_variant()
    w, h = 80, 60
    K = intrinsic_matrix(70.0, 70.0, 43.3, 27.9)
    T = look_at([0.1, -0.2, 0.5], [0.0, 0.0, 0.0])
    sensor = mi.load_dict(sensor_dict(T, K, (w, h), spp=1))
    for u, v in [(0, 0), (43, 28), (79, 59), (10, 50)]:
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f((u + 0.5) / w, (v + 0.5) / h), mi.Point2f(0.5, 0.5))
        d_world = np.array(ray.d, dtype=np.float64).ravel()
        d_cam = T[:3, :3].T @ d_world
        assert np.allclose(d_cam[:2] / d_cam[2], [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]],
                           atol=1e-5)


def test_plane_gives_exact_z_depth_and_normals():
    """Looking straight down at the table top from 0.35 m: depth 0.35 everywhere, normal (0,0,-1)."""
    r = Renderer(RenderConfig(quality="preview"), objects=[])
    T = make_pose(np.diag([1.0, -1.0, -1.0]), [0.02, -0.03, 0.35])  # z down, image y along -y_world
    K = D435.scaled_K(80, 45)
    gt = r.render_ground_truth(_scene(), T, K, (80, 45))
    assert isinstance(gt, GroundTruth)
    assert gt.depth_m.dtype == np.float32 and gt.depth_m.shape == (45, 80)
    np.testing.assert_allclose(gt.depth_m, 0.35, atol=1e-5)
    np.testing.assert_allclose(gt.normals_cam, np.broadcast_to([0, 0, -1.0], (45, 80, 3)), atol=1e-5)
    assert not gt.mask.any() and not gt.instance.any()


def _ray_sphere(K, size, T_world_cam, centre, radius):
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    c = T_world_cam[:3, :3].T @ (np.asarray(centre) - T_world_cam[:3, 3])  # centre, camera frame
    a, b, cc = (d * d).sum(-1), -2 * (d @ c), c @ c - radius ** 2
    disc = b * b - 4 * a * cc
    hit = disc > 0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    p = d * t[..., None]
    n = (p - c) / radius
    return hit, t, n  # t is z-depth since d_z = 1


def test_sphere_mask_depth_and_normals_match_analytic():
    radius, xyz = 0.05, np.array([0.03, -0.02, 0.0])
    centre = xyz + [0, 0, radius]
    r = Renderer(RenderConfig(quality="preview"), objects=[_Obj(7, _sphere(radius), GLASS)])
    size = (160, 120)
    K = intrinsic_matrix(150.0, 150.0, 81.2, 57.7)
    T = look_at([0.25, -0.3, 0.3], centre)
    gt = r.render_ground_truth(_scene([_placed(7, xyz, 3)]), T, K, size)
    hit, z, n = _ray_sphere(K, size, T, centre, radius)
    disagree = gt.mask != hit
    assert hit.sum() > 600 and disagree.sum() < 0.02 * hit.sum()  # only a few rim pixels
    np.testing.assert_array_equal(gt.instance[gt.mask], 3)
    inner = hit & gt.mask
    assert np.max(np.abs(gt.depth_m[inner] - z[inner])) < 1e-3  # icosphere chord error
    cos = np.clip((gt.normals_cam[inner] * n[inner]).sum(-1), -1, 1)
    angle = np.degrees(np.arccos(cos))
    assert np.median(angle) < 0.5 and np.percentile(angle, 99) < 3.0
    np.testing.assert_allclose(np.linalg.norm(gt.normals_cam, axis=-1), 1.0, atol=1e-5)
    assert gt.poses_cam.keys() == {7} and gt.object_ids == {3: 7}
    np.testing.assert_allclose(gt.poses_cam[7], np.linalg.inv(T) @ make_pose(np.eye(3), xyz), atol=1e-12)


@pytest.mark.parametrize("camera", [D435, L515])
def test_known_point_lands_on_its_projected_pixel(camera):
    """A small bright ball's image centroid (RGB and instance map) sits at project(centre, K)."""
    radius, xyz = 0.008, np.array([0.04, 0.03, 0.0])
    centre = xyz + [0, 0, radius]
    obj = _Obj(2, _sphere(radius, 4), Material("diffuse", tint=(1.0, 1.0, 1.0)))
    dark = TableCover("plain", (0.02, 0.02, 0.02), (0.02, 0.02, 0.02), 0.2)
    r = Renderer(RenderConfig(quality="preview", spp=16, exposure=1.0), objects=[obj])
    size = (160, 90)
    K = camera.scaled_K(*size)
    T = look_at([0.1, -0.15, 0.45], [0.0, 0.0, 0.0])
    scene = _scene([_placed(2, xyz)], cover=dark,
                   lights=(Light("rect", (0.05, 0.0, 0.8), (0, 0, 0), 0.6, (40.0, 40.0, 40.0)),))
    uv_true = project((np.linalg.inv(T) @ np.append(centre, 1.0))[None, :3], K)[0]
    gt = r.render_ground_truth(scene, T, K, size)
    vv, uu = np.nonzero(gt.instance == 2)
    assert np.hypot(uu.mean() - uv_true[0], vv.mean() - uv_true[1]) < 0.25
    rgb = r.render_rgb(scene, T, K, size)
    u0, v0 = np.rint(uv_true).astype(int)
    window = rgb[v0 - 8:v0 + 9, u0 - 8:u0 + 9].astype(np.float64).mean(-1)
    vv, uu = np.nonzero(window > 0.5 * window.max())
    uu, vv = uu + u0 - 8, vv + v0 - 8
    assert np.hypot(uu.mean() - uv_true[0], vv.mean() - uv_true[1]) < 0.6


def _mean_abs(a, b, m):
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64))[m].mean())


def test_glass_refracts_the_background():
    """A glass ball over a checker cover: index-matched glass (ior ~ air) is invisible, real glass
    (ior 1.5) displaces and inverts the checker, an opaque ball hides it."""
    xyz = [0.0, 0.0, 0.0]
    radius = 0.04
    size = (80, 60)
    K = intrinsic_matrix(90.0, 90.0, 39.5, 29.5)
    T = look_at([0.0, -0.18, 0.3], [0.0, 0.0, radius])
    cfg = RenderConfig(quality="preview", spp=32, exposure=1.0, max_depth=16, rr_depth=16)
    # The light is behind the ball (seen from the camera), so its shadow falls in front of it and
    # the cover seen through it is directly lit.
    light = (Light("rect", (0.0, 0.6, 1.0), (0, 0, 0), 1.2, (8.0, 8.0, 8.0)),)

    def render(material):
        objs = [_Obj(1, _sphere(radius, 4), material)]
        scene = _scene([_placed(1, xyz)] if material is not None else [], lights=light)
        return Renderer(cfg, objects=objs).render_rgb(scene, T, K, size, seed=1)

    empty = render(None)
    matched = render(Material("dielectric", ior=1.0))
    glass = render(GLASS)
    opaque = render(WHITE)
    gt = Renderer(cfg, objects=[_Obj(1, _sphere(radius, 4), GLASS)]).render_ground_truth(
        _scene([_placed(1, xyz)]), T, K, size)
    m = gt.mask
    assert m.sum() > 200
    noise = _mean_abs(matched, empty, m)
    assert noise < 12.0  # index-matched glass ~ no object (sampling noise only)
    assert _mean_abs(glass, empty, m) > 4 * noise + 20  # the checker seen through it moved
    assert _mean_abs(glass, opaque, m) > 4 * noise + 20
    assert _mean_abs(glass, empty, ~m) < 3 * noise + 15  # elsewhere little changes


def test_same_scene_and_seed_give_the_same_image():
    objs = [_Obj(1, _sphere(0.03, 3), GLASS), _Obj(2, _sphere(0.02, 3), Material("conductor", conductor="Cr"))]
    scene = _scene([_placed(1, [0, 0, 0]), _placed(2, [0.06, 0.02, 0])])
    K = D435.scaled_K(80, 45)
    T = fixed_view(20.0, 50.0, 0.5)
    a = Renderer(RenderConfig(quality="preview"), objects=objs).render_rgb(scene, T, K, (80, 45), seed=5)
    b = Renderer(RenderConfig(quality="preview"), objects=objs).render_rgb(
        Scene.from_dict(scene.to_dict()), T, K, (80, 45), seed=5)
    assert a.dtype == np.uint8 and a.shape == (45, 80, 3)
    np.testing.assert_array_equal(a, b)


def test_mask_holds_only_targets_and_all_materials_render():
    mats = [GLASS, GLASS, Material("rough_dielectric", roughness=0.2), Material("dielectric", tint=(0.4, 0.7, 0.4)),
            Material("conductor", conductor="Al"), Material("rough_conductor", roughness=0.3, perforation=0.3),
            Material("plastic", roughness=0.3, tint=(0.7, 0.2, 0.2), texture_seed=4)]
    objs = [_Obj(i + 1, _sphere(0.02, 3), m, "distractor" if m.kind == "plastic" else "target")
            for i, m in enumerate(mats)]
    placed = [_placed(o.id, [0.05 * (i % 4) - 0.075, 0.05 * (i // 4) - 0.025, 0]) for i, o in enumerate(objs)]
    r = Renderer(RenderConfig(quality="preview", spp=4), objects=objs)
    scene = _scene(placed)
    K = D435.scaled_K(80, 45)
    T = fixed_view(-90.0, 65.0, 0.45)
    gt = r.render_ground_truth(scene, T, K, (80, 45))
    assert set(np.unique(gt.instance)) == {0, 1, 2, 3, 4, 5, 6, 7}  # same BSDF, still separate
    np.testing.assert_array_equal(gt.mask, np.isin(gt.instance, [1, 2, 3, 4, 5, 6]))
    rgb = r.render_rgb(scene, T, K, (80, 45))
    assert rgb.std() > 5


def test_bad_camera_input_raises():
    r = Renderer(RenderConfig(quality="preview"), objects=[])
    with pytest.raises(ValueError, match="K"):
        r.render_ground_truth(_scene(), np.eye(4), np.eye(2), (8, 6))
    with pytest.raises(ValueError, match="size"):
        r.render_ground_truth(_scene(), np.eye(4), D435.K, (8, 0))
    with pytest.raises(ValueError, match="quality"):
        RenderConfig(quality="ultra")
    with pytest.raises(KeyError, match="object id 9"):
        r.render_rgb(_scene([_placed(9, [0, 0, 0])]), fixed_view(), D435.scaled_K(8, 6), (8, 6))


def test_stratified_spp_rounds_up_to_a_square():
    assert RenderConfig().samples_per_pixel == 4
    assert RenderConfig(spp=10, sampler="stratified").samples_per_pixel == 16
    assert replace(RenderConfig(), quality="preview").samples_per_pixel == 2


def test_generated_scene_end_to_end_is_deterministic():
    """make_scene -> RGB + ground truth twice from the same seed: identical bytes; sane GT."""
    from sim.scene.generate import make_scene

    size = (80, 45)
    K = D435.scaled_K(*size)
    outs = []
    for _ in range(2):
        scene = make_scene(21, "cluttered", "train")
        r = Renderer(RenderConfig(quality="preview", spp=4))
        T = scene.viewpoints()[100]
        outs.append((r.render_rgb(scene, T, K, size, seed=2), r.render_ground_truth(scene, T, K, size)))
    (rgb_a, gt_a), (rgb_b, gt_b) = outs
    np.testing.assert_array_equal(rgb_a, rgb_b)
    np.testing.assert_array_equal(gt_a.depth_m, gt_b.depth_m)
    assert gt_a.mask.any() and (gt_a.depth_m > 0).all()  # every pixel hits the room
    assert 0.2 < gt_a.depth_m[gt_a.mask].min() and gt_a.depth_m.max() < 6.0
    assert set(gt_a.poses_cam) == {o.object_id for o in scene.objects}


def test_perforation_mask_has_the_requested_open_area():
    from sim.render.textures import perforation_mask

    for f in (0.1, 0.3, 0.45):
        opacity = perforation_mask(f, cols=20, rows=10, px_per_cell=12)
        assert opacity.shape == (120, 240)
        assert abs((opacity == 0).mean() - f) < 0.03
    with pytest.raises(ValueError, match="open_fraction"):
        perforation_mask(0.9, 4, 4)


def test_perforated_object_lets_the_background_through():
    """A white box over a black cover, seen from above: perforated, it is darker than solid."""
    box = trimesh.creation.box([0.16, 0.16, 0.01]).apply_translation([0, 0, 0.005])
    black = TableCover("plain", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.2)
    T = make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
    K = intrinsic_matrix(100.0, 100.0, 39.5, 29.5)
    means = {}
    for f in (0.0, 0.45):
        obj = _Obj(1, box, Material("diffuse", tint=(0.9, 0.9, 0.9), perforation=f, hole_pitch_m=0.01))
        r = Renderer(RenderConfig(quality="preview", spp=16, exposure=1.0, firefly_ratio=None), objects=[obj])
        scene = _scene([_placed(1, [0, 0, 0])], cover=black)
        gt = r.render_ground_truth(scene, T, K, (80, 60))
        means[f] = float(r.render_linear(scene, T, K, (80, 60))[gt.instance == 1].mean())
    assert means[0.45] < 0.85 * means[0.0]


def _shadow_scene(plate_material):
    """A 20 × 20 × 1 cm plate floating 30 cm over a uniform cover, lit from straight above.

    Returns (renderer factory, scene, T, K, size, shadow mask, lit mask): the masks select cover
    pixels under the plate's shadow and well outside it (the camera looks under the plate)."""
    plate = trimesh.creation.box(extents=(0.2, 0.2, 0.01))
    objs = [_Obj(1, plate, plate_material)] if plate_material is not None else []
    cover = TableCover("checker", (0.6, 0.6, 0.6), (0.6, 0.6, 0.6), 0.04)
    lights = (Light("rect", (0.0, 0.0, 1.2), (0, 0, 0), 0.3, (30.0, 30.0, 30.0)),)
    scene = _scene([_placed(1, [0.0, 0.0, 0.3])] if objs else [], cover=cover, lights=lights)
    size = (96, 72)
    K = intrinsic_matrix(80.0, 80.0, 47.5, 35.5)
    T = look_at([0.55, 0.0, 0.2], [0.0, 0.0, 0.0])
    uv = project((np.linalg.inv(T) @ np.array([[0, 0, 0, 1], [0.3, 0, 0, 1.0]]).T).T[:, :3], K)
    vv, uu = np.mgrid[:size[1], :size[0]]

    def disc(c, r):
        return (uu - c[0]) ** 2 + (vv - c[1]) ** 2 < r ** 2

    def renderer(integrator, spp=16):
        cfg = RenderConfig(spp=spp, exposure=1.0, integrator=integrator, firefly_ratio=None, denoise=False)
        return Renderer(cfg, objects=objs)

    return renderer, scene, T, K, size, disc(uv[0], 4), disc(uv[1], 4)


def test_transparent_shadows_attenuate_by_fresnel_and_remove_caustic_noise():
    """Under a clear glass plate the cover gets (1 - F)² ≈ 0.92 of the light (two faces, F ≈ 0.04
    at normal incidence), smoothly; the plain path tracer finds that light only by chance (noisy);
    an opaque plate casts a dark shadow either way."""
    renderer, scene, T, K, size, shadow, lit = _shadow_scene(GLASS)
    ts = renderer("transparent_shadows").render_linear(scene, T, K, size, seed=3).mean(axis=2)
    path = renderer("path").render_linear(scene, T, K, size, seed=3).mean(axis=2)
    renderer_empty, empty_scene = _shadow_scene(None)[:2]
    empty = renderer_empty("transparent_shadows").render_linear(empty_scene, T, K, size, seed=3).mean(axis=2)
    ratio = ts[shadow].mean() / empty[shadow].mean()
    assert 0.86 < ratio < 0.97, ratio
    assert ts[shadow].std() < 0.5 * path[shadow].std()
    renderer, scene, T, K, size, shadow, lit = _shadow_scene(WHITE)
    opaque = renderer("transparent_shadows").render_linear(scene, T, K, size, seed=3).mean(axis=2)
    assert opaque[shadow].mean() < 0.5 * opaque[lit].mean()


def test_transparent_shadows_match_the_path_tracer_without_glass():
    """With no transmissive surface the two integrators estimate the same image."""
    renderer, scene, T, K, size, _, _ = _shadow_scene(WHITE)
    ts = renderer("transparent_shadows", 64).render_linear(scene, T, K, size, seed=5)
    path = renderer("path", 64).render_linear(scene, T, K, size, seed=6)
    assert abs(ts.mean() / path.mean() - 1.0) < 0.03
    np.testing.assert_allclose(ts.reshape(-1, 3).mean(0), path.reshape(-1, 3).mean(0), rtol=0.03)


def test_frosted_glass_passes_less_light_than_clear_glass_without_the_noise():
    """A rough dielectric plate scatters part of the light out of the straight line: its
    transparent shadow lies between the clear plate's and an opaque plate's, and is far smoother
    than the plain path tracer's estimate of it."""
    frosted = Material("rough_dielectric", ior=1.5, roughness=0.3)
    means = {}
    for name, material in (("clear", GLASS), ("frosted", frosted), ("opaque", WHITE)):
        renderer, scene, T, K, size, shadow, lit = _shadow_scene(material)
        img = renderer("transparent_shadows").render_linear(scene, T, K, size, seed=4).mean(axis=2)
        means[name] = img[shadow].mean()
        if name == "frosted":
            path = renderer("path").render_linear(scene, T, K, size, seed=4).mean(axis=2)
            assert img[shadow].std() < 0.3 * path[shadow].std()
    assert means["opaque"] < 0.5 * means["frosted"] and means["frosted"] < 0.95 * means["clear"]


def test_denoiser_features_come_from_the_same_samples():
    """Albedo and normal AOVs of the transparent-shadow tracer: looking down at a plain cover the
    albedo is the cover's colour and the normal world +z; on a glass ball the normal is the ball's
    (first hit) and the albedo that of the cover seen through it; the radiance is that of the
    render without features at the same seed."""
    radius, xyz = 0.04, np.array([0.0, 0.0, 0.0])
    grey = TableCover("plain", (0.6, 0.6, 0.6), (0.6, 0.6, 0.6), 0.2)
    r = Renderer(RenderConfig(spp=4, exposure=1.0, denoise=False), objects=[_Obj(1, _sphere(radius, 4), GLASS)])
    scene = _scene([_placed(1, xyz)], cover=grey)
    size = (64, 48)
    K = intrinsic_matrix(60.0, 60.0, 31.5, 23.5)
    T = make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
    color, albedo, normal = r.render_features(scene, T, K, size, seed=7)
    plain, none_a, none_n = r.render_features(scene, T, K, size, seed=7, features=False)
    assert none_a is None and none_n is None
    np.testing.assert_allclose(color, plain, rtol=1e-5, atol=1e-6)
    gt = r.render_ground_truth(scene, T, K, size)
    cover = ~binary_dilation(gt.mask, iterations=2)  # clear of the ball's rim (mixed pixels)
    assert abs(np.median(albedo[cover]) - 0.6) < 0.02  # the plain cover's linear colour
    assert np.abs(albedo[cover] - 0.6).max() < 0.08  # (± the texture's grain)
    np.testing.assert_allclose(normal[cover], np.broadcast_to([0, 0, 1.0], normal[cover].shape), atol=1e-3)
    hit, _, n_cam = _ray_sphere(K, size, T, xyz + [0, 0, radius], radius)
    inner = hit & gt.mask & (n_cam[..., 2] < -0.5)  # the ball's top, facing the camera
    n_world = normal[inner] / np.linalg.norm(normal[inner], axis=-1, keepdims=True)
    assert np.median((n_world * (n_cam[inner] @ T[:3, :3].T)).sum(-1)) > 0.99
    # (1 - F)² of the two faces times the cover, plus a little reflected room.
    assert 0.8 * 0.6 < np.median(albedo[inner]) < 1.05 * 0.6


def _denoise_scene():
    objs = [_Obj(1, _sphere(0.03, 4), GLASS), _Obj(2, _sphere(0.025, 4), Material("rough_dielectric", roughness=0.2)),
            _Obj(3, _sphere(0.02, 3), Material("plastic", roughness=0.3, tint=(0.7, 0.2, 0.2), texture_seed=4),
                 "distractor")]
    placed = [_placed(1, [0.0, 0.0, 0.0]), _placed(2, [0.07, 0.02, 0.0]), _placed(3, [-0.06, 0.03, 0.0])]
    return objs, _scene(placed)


def test_denoised_low_spp_is_closer_to_the_reference_than_raw_also_on_glass():
    """4 spp denoised by OIDN beats 4 spp raw against a 128-spp reference (8-bit sRGB), on the
    whole image and more on the glass mask; the denoised image keeps its mean."""
    objs, scene = _denoise_scene()
    size = (80, 60)
    K = intrinsic_matrix(90.0, 90.0, 39.5, 29.5)
    T = look_at([0.0, -0.2, 0.3], [0.0, 0.0, 0.02])

    def render(spp, denoise, seed):
        cfg = RenderConfig(spp=spp, exposure=1.0, denoise=denoise)
        return Renderer(cfg, objects=objs).render_linear(scene, T, K, size, seed=seed)

    ref = render(128, False, 100)
    raw, clean = render(4, False, 1), render(4, True, 1)
    mask = Renderer(RenderConfig(), objects=objs).render_ground_truth(scene, T, K, size).mask
    assert mask.sum() > 300

    gain = Renderer(RenderConfig(), objects=objs).exposure_gain(ref)

    def rmse(img, where):  # 8-bit sRGB, as the dataset stores it
        a, b = (linear_to_srgb8(x * gain).astype(np.float64) for x in (img, ref))
        return float(np.sqrt(np.mean((a - b)[where] ** 2)))

    everywhere = np.ones_like(mask)
    # Measured 17.7 vs 22.2 and 25.2 vs 40.6: the checker's edges keep the anti-aliasing error of
    # 4 samples (the albedo has it too), the noise on and through the glass goes.
    assert rmse(clean, everywhere) < 0.9 * rmse(raw, everywhere)
    assert rmse(clean, mask) < 0.75 * rmse(raw, mask)
    assert abs(clean.mean() / raw.mean() - 1.0) < 0.05
    assert clean.dtype == np.float32 and clean.shape == (60, 80, 3) and clean.min() >= 0


def test_denoised_render_is_deterministic_and_path_integrator_denoises_too():
    objs, scene = _denoise_scene()
    K = D435.scaled_K(64, 36)
    T = fixed_view(20.0, 55.0, 0.4)
    a, b = (Renderer(RenderConfig(spp=2, denoise=True), objects=objs).render_rgb(scene, T, K, (64, 36), seed=3)
            for _ in range(2))
    np.testing.assert_array_equal(a, b)  # same machine, same bytes (not pinned across CPUs)
    p = Renderer(RenderConfig(spp=2, denoise=True, integrator="path"), objects=objs)
    color, albedo, normal = p.render_features(scene, T, K, (64, 36), seed=3)
    assert albedo.shape == normal.shape == (36, 64, 3) and albedo.max() <= 1.0 and normal.std() > 0.1
    assert p.render_rgb(scene, T, K, (64, 36), seed=3).std() > 5


def test_denoise_config_and_bad_input():
    from sim.render.config import PRESETS
    from sim.render.denoise import denoise

    assert RenderConfig().denoised == PRESETS["default"][2]
    assert RenderConfig(denoise=False).denoised is False and RenderConfig(denoise=True).denoised is True
    with pytest.raises(ValueError, match="denoiser_quality"):
        RenderConfig(denoiser_quality="ultra")
    with pytest.raises(ValueError, match="denoise must be"):
        RenderConfig(denoise="yes")
    img = np.full((4, 5, 3), 0.5, np.float32)
    with pytest.raises(ValueError, match="albedo must have"):
        denoise(img, img[:3], img)
    with pytest.raises(ValueError, match="color must be"):
        denoise(img[..., 0], img, img)
    with pytest.raises(ValueError, match="quality"):
        denoise(img, img, img, quality="best")


@pytest.mark.parametrize("n_in, n_out", [(640, 320), (360, 240), (1280, 320), (720, 240), (100, 37), (50, 50)])
def test_grid_pixels_are_the_ones_a_nearest_resize_reads(n_in, n_out):
    """The grid's indices equal what torch's and OpenCV's nearest resizes read (the DFNet inference
    uses both), found by resizing an image of its own indices."""
    import cv2
    import torch
    import torch.nn.functional as F

    from sim.render.pixel_grid import nearest_source_indices

    idx = nearest_source_indices(n_in, n_out)
    ramp = torch.arange(n_in, dtype=torch.float32)[None, None, None, :]
    np.testing.assert_array_equal(idx, F.interpolate(ramp, size=(1, n_out), mode="nearest").numpy().ravel())
    row = np.arange(n_in, dtype=np.float32)[None, :]
    np.testing.assert_array_equal(idx, cv2.resize(row, (n_out, 1), interpolation=cv2.INTER_NEAREST).ravel())


def test_expanded_grid_resizes_back_to_the_grid():
    from sim.render.pixel_grid import expand_grid, grid_pixels

    size, grid = (64, 36), (32, 24)
    cols, rows = grid_pixels(size, grid)
    values = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    full = expand_grid(values, cols, rows, size)
    assert full.shape == (36, 64, 3)
    np.testing.assert_array_equal(full[rows][:, cols], values)
    np.testing.assert_array_equal(full[:, 1], full[:, 0])  # an unrendered pixel copies the one before it
    with pytest.raises(ValueError, match="grid"):
        grid_pixels(size, (65, 24))


def test_grid_render_gives_the_full_render_at_the_pixels_it_renders():
    """At the same samples per pixel the grid render's pixels estimate what the full render's do
    (both against a 256-spp reference: the same error within 20 %); deterministic by seed."""
    objs = [_Obj(1, _sphere(0.03, 3), GLASS), _Obj(2, _sphere(0.02, 3), WHITE)]
    scene = _scene([_placed(1, [0, 0, 0]), _placed(2, [0.06, 0.02, 0])])
    size, grid = (96, 54), (48, 36)
    K, T = D435.scaled_K(*size), fixed_view(20.0, 50.0, 0.4)
    cfg = RenderConfig(spp=16, exposure=1.0, denoise=False, firefly_ratio=None)
    r = Renderer(cfg, objects=objs)
    from sim.render.pixel_grid import grid_pixels

    cols, rows = grid_pixels(size, grid)
    ref = Renderer(replace(cfg, spp=256), objects=objs).render_linear(scene, T, K, size, seed=3)[rows][:, cols]
    full = r.render_linear(scene, T, K, size, seed=1)[rows][:, cols]
    on_grid = r.render_linear(scene, T, K, size, seed=1, grid=grid)
    assert on_grid.shape == (36, 48, 3)
    err_full, err_grid = (float(np.sqrt(np.mean((x - ref) ** 2))) for x in (full, on_grid))
    assert err_grid < 1.2 * err_full + 1e-3, (err_grid, err_full)
    assert abs(float(on_grid.mean()) - float(ref.mean())) < 0.05 * float(ref.mean())
    a = Renderer(RenderConfig(quality="preview"), objects=objs).render_rgb(scene, T, K, size, seed=4, grid=grid)
    b = Renderer(RenderConfig(quality="preview"), objects=objs).render_rgb(scene, T, K, size, seed=4, grid=grid)
    assert a.shape == (54, 96, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="transparent-shadow"):
        Renderer(replace(cfg, integrator="path"), objects=objs).render_linear(scene, T, K, size, grid=grid)


def test_renderer_keeps_one_state_and_frees_the_last_before_the_next():
    """A new state's Mitsuba scenes are loaded after the old state's (and the sensors' kernels
    recorded on them) are released, so that Dr.Jit numbers its shapes as the old ones were."""
    from sim import jit

    objs = [_Obj(1, _sphere(0.03, 3), GLASS)]
    r = Renderer(RenderConfig(quality="preview"), objects=objs)
    a, b = _scene([_placed(1, [0, 0, 0])]), _scene([_placed(1, [0.01, 0, 0])])
    lit_a, unlit_a = r.mitsuba_scene(a), r.mitsuba_scene(a, include_lights=False)
    assert r.mitsuba_scene(a) is lit_a and r.mitsuba_scene(a, include_lights=False) is unlit_a
    mi = ensure_variant()
    jit.kernels(mi, unlit_a)
    assert any(kept is unlit_a for kept, _ in jit._KERNELS.values())
    lit_b = r.mitsuba_scene(b)
    assert lit_b is not lit_a and list(r._cached.values()) == [lit_b]
    assert not any(kept is unlit_a for kept, _ in jit._KERNELS.values())
