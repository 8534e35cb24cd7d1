"""The Mitsuba renderer of scenes: path-traced RGB and exact ground truth per viewpoint."""

from __future__ import annotations

import gc
import hashlib
import logging
from collections.abc import Callable, Mapping

import numpy as np

from sim.jit import channels, release_scene, to_dr_points
from sim.mitsuba_setup import ensure_variant
from sim.render.camera import check_camera, sensor_dict
from sim.render.config import INTEGRATORS, RenderConfig
from sim.render.denoise import denoise
from sim.render.ground_truth import GroundTruth, ground_truth
from sim.render.pixel_grid import expand_grid, grid_pixels, jittered_rays
from sim.render.scene_dict import scene_dict

log = logging.getLogger(__name__)


def _make_lookup(objects) -> Callable:
    if objects is None:
        from sim.objects import get_object

        return get_object
    if callable(objects):
        return objects
    table = dict(objects) if isinstance(objects, Mapping) else {int(o.id): o for o in objects}

    def lookup(object_id):
        try:
            return table[int(object_id)]
        except KeyError:
            raise KeyError(f"object id {object_id} is not among the renderer's objects "
                           f"{sorted(table)}") from None

    return lookup


def remove_fireflies(linear: np.ndarray, ratio: float, floor: float) -> np.ndarray:
    """Replace isolated over-bright pixels (luminance > ratio·(3×3 median) + floor) by the
    3×3 median colour; returns a new (H, W, 3) float32 array."""
    import cv2

    img = np.ascontiguousarray(linear, dtype=np.float32)
    med = cv2.medianBlur(img, 3)
    weights = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    hot = img @ weights > ratio * (med @ weights) + floor
    return np.where(hot[..., None], med, img)


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB (H,W,3) float -> uint8 sRGB (clipped to [0, 1] first)."""
    x = np.clip(np.nan_to_num(linear, nan=0.0, posinf=1.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.rint(s * 255.0).astype(np.uint8)


class Renderer:
    """Renders :class:`sim.scene.Scene` views with Mitsuba 3.

    Args:
        config: sampling and exposure settings.
        objects: where object ids are resolved: ``None`` = ``sim.objects.get_object``, a
            mapping id -> spec, a sequence of specs (by ``.id``), or a callable id -> spec. A spec
            needs ``mesh()`` (trimesh, object frame), ``material`` and ``kind``.

    The Mitsuba scenes of the last state are kept (a capture needs a state lit for RGB and ground
    truth and unlit for the IR sensors), so rendering many views of one scene loads each once.
    """

    def __init__(self, config: RenderConfig | None = None, objects=None) -> None:
        self.config = config or RenderConfig()
        self._lookup = _make_lookup(objects)
        self._cached: dict[tuple[str, bool], object] = {}  # (state hash, lit) -> mi.Scene
        self.mi = ensure_variant()
        self._integrator = self._integrator_type(self.config.integrator)

    def _integrator_type(self, name: str) -> str:
        """The Mitsuba plugin for ``name``; the Python integrator needs a JIT (llvm/cuda) variant."""
        if name == "transparent_shadows":
            if self.mi.variant().startswith("scalar"):
                log.warning("transparent shadows need a JIT variant; %s renders with the plain path tracer",
                            self.mi.variant())
                return "path"
            from sim.render.integrator import register

            register()
        return INTEGRATORS[name]

    def mitsuba_scene(self, scene, include_lights: bool = True):
        """The loaded ``mi.Scene`` of ``scene`` (objects with their BSDFs, table, room, lights).

        Shape ids follow :mod:`sim.render.scene_dict` (``obj_{instance:03d}``, ``cover``, ...).
        ``include_lights=False`` leaves the visible-light emitters out (e.g. for IR sensors).

        Only one state is kept (lit and unlit): a new state's scenes are loaded after the old
        state's are freed. Why: Dr.Jit numbers the BSDFs and shapes of every live scene in one
        registry and compiles their numbers into each kernel's layout, so a state loaded while the
        last one lives gets other numbers and every render and sensor kernel compiles anew (0.3-2 s
        of LLVM each, about 0.9 s an attempt in the trials); loaded into the numbers the last state
        freed, it replays the kernels compiled for that one.
        """
        state = hashlib.sha1(scene.to_json_str().encode()).hexdigest()
        key = (state, bool(include_lights))
        if key in self._cached:
            return self._cached[key]
        stale = [k for k in self._cached if k[0] != state]
        if stale:
            for k in stale:
                release_scene(self._cached.pop(k))
            gc.collect()  # a scene held only by reference cycles must go before the next is numbered
        # optimize=False: Mitsuba would otherwise merge meshes sharing a BSDF into one shape,
        # losing the per-object shape ids the instance map needs.
        mi_scene = self.mi.load_dict(scene_dict(scene, self._lookup, include_lights), optimize=False)
        self._cached[key] = mi_scene
        return mi_scene

    def target_instances(self, scene) -> set:
        """Instance numbers of the scene's target objects (the transparent-object mask)."""
        return {o.instance for o in scene.objects if self._lookup(o.object_id).kind == "target"}

    def _integrator_dict(self, features: bool) -> dict:
        """The integrator; with ``features`` it also returns albedo and normal of the same samples
        (the transparent-shadow tracer itself, Mitsuba's ``path`` wrapped in an ``aov`` integrator:
        both give channels RGB, albedo RGB, normal XYZ)."""
        cfg = self.config
        d = {"type": self._integrator, "max_depth": cfg.max_depth, "rr_depth": cfg.rr_depth}
        if not features:
            return d
        if self._integrator == INTEGRATORS["transparent_shadows"]:
            return {**d, "denoise_aovs": True}
        return {"type": "aov", "aovs": "albedo:albedo,nn:sh_normal", "radiance": d}

    def render_features(self, scene, T_world_cam, K, size, seed: int = 0, features: bool = True):
        """The raw path-traced radiance and, with ``features``, the denoiser's feature images.

        Returns:
            (linear, albedo, normal): (H, W, 3) float32 linear radiance (NaN/inf samples zeroed,
            fireflies removed unless ``config.firefly_ratio`` is None), albedo in [0, 1] and
            world-space normals (averaged over the pixel's samples); the last two are ``None``
            without ``features``.
        """
        T, K, size = check_camera(T_world_cam, K, size)
        cfg = self.config
        spp = cfg.samples_per_pixel
        sensor = self.mi.load_dict(sensor_dict(T, K, size, spp=spp, sampler=cfg.sampler_type,
                                               near_clip_m=cfg.near_clip_m))
        integrator = self.mi.load_dict(self._integrator_dict(features))
        img = np.array(self.mi.render(self.mitsuba_scene(scene), sensor=sensor, integrator=integrator,
                                      spp=spp, seed=int(seed)), dtype=np.float32)
        if img.shape[-1] != (9 if features else 3):
            raise RuntimeError(f"the integrator returned {img.shape[-1]} channels, expected {9 if features else 3}")
        return self._split_channels(img, features)

    def render_features_grid(self, scene, T_world_cam, K, size, grid, seed: int = 0, features: bool = True):
        """:meth:`render_features` at the pixels of a ``size`` image that a nearest-neighbour resize
        to ``grid`` = (width, height) reads (:mod:`sim.render.pixel_grid`), each over its own pixel
        footprint at the configured samples per pixel; arrays (gh, gw, 3) (the fireflies are judged
        on the grid). Needs the transparent-shadow integrator."""
        import drjit as dr

        if self._integrator != INTEGRATORS["transparent_shadows"]:
            raise ValueError(f"a grid render needs the transparent-shadow integrator, this renderer uses "
                             f"{self._integrator!r}")
        T, K, size = check_camera(T_world_cam, K, size)
        cfg, mi = self.config, self.mi
        cols, rows = grid_pixels(size, grid)
        spp = cfg.samples_per_pixel
        o, d = jittered_rays(T, K, cols, rows, spp, cfg.near_clip_m, np.random.default_rng(int(seed)))
        sampler = mi.load_dict({"type": "independent", "sample_count": spp})
        # the seed as an opaque value: as a literal, every new seed would compile a new LLVM kernel
        sampler.seed(dr.opaque(mi.UInt32, int(seed) % (1 << 32)), len(o))
        integrator = mi.load_dict(self._integrator_dict(features))
        L, _, aovs = integrator.sample(self.mitsuba_scene(scene), sampler,
                                       mi.Ray3f(to_dr_points(mi, o), to_dr_points(mi, d, mi.Vector3f)))
        samples = channels([L[0], L[1], L[2], *aovs]).T.astype(np.float32)
        img = samples.reshape(len(rows), len(cols), spp, -1).mean(axis=2)
        return self._split_channels(img, features)

    def _split_channels(self, img: np.ndarray, features: bool) -> tuple:
        """(linear, albedo, normal) of an (..., 3 or 9) render: the radiance with NaN/inf samples
        zeroed and fireflies removed (unless ``config.firefly_ratio`` is None); the features, or
        ``None`` without ``features``."""
        cfg = self.config
        linear = np.nan_to_num(img[..., :3], nan=0.0, posinf=0.0)
        if cfg.firefly_ratio is not None:
            linear = remove_fireflies(linear, cfg.firefly_ratio, cfg.firefly_floor)
        if not features:
            return linear, None, None
        return linear, img[..., 3:6], img[..., 6:9]

    def render_linear(self, scene, T_world_cam, K, size, seed: int = 0, grid=None) -> np.ndarray:
        """Linear RGB radiance, (H, W, 3) float32, before exposure and gamma: the path-traced
        image of :meth:`render_features`, denoised when ``config.denoised``; with ``grid``, the
        (gh, gw, 3) image of :meth:`render_features_grid`, denoised on that grid."""
        features = self.config.denoised
        if grid is None:
            linear, albedo, normal = self.render_features(scene, T_world_cam, K, size, seed, features)
        else:
            linear, albedo, normal = self.render_features_grid(scene, T_world_cam, K, size, grid, seed, features)
        if self.config.denoised:
            linear = denoise(linear, albedo, normal, self.config.denoiser_quality)
        return linear

    def exposure_gain(self, linear: np.ndarray) -> float:
        """The exposure multiplier for a linear image (fixed, or the automatic one)."""
        if self.config.exposure is not None:
            return float(self.config.exposure)
        lum = linear @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
        median = float(np.median(lum))
        lo, hi = self.config.auto_exposure_range
        return float(np.clip(self.config.auto_exposure_target / max(median, 1e-6), lo, hi))

    def object_spec(self, object_id: int):
        """The object spec the renderer draws ``object_id`` with (its ``objects`` lookup)."""
        return self._lookup(object_id)

    def render_rgb(self, scene, T_world_cam, K, size, seed: int = 0, grid=None) -> np.ndarray:
        """The colour image of a view: (H, W, 3) uint8 sRGB.

        Args:
            scene: a :class:`sim.scene.Scene`.
            T_world_cam: 4×4 camera pose, OpenCV axes (x right, y down, z forward).
            K: 3×3 pinhole intrinsics at ``size``; size: (width, height) pixels.
            seed: sampler seed (same seed -> same image).
            grid: ``None`` renders every pixel; (width, height) renders only the pixels a
                nearest-neighbour resize to it reads (a network's working size, about a third of
                the time at 640×360 → 320×240) and fills every other pixel with a copy of the
                rendered one at or before it (:func:`sim.render.pixel_grid.expand_grid`): the image
                is for that network, blocky to the eye.
        """
        linear = self.render_linear(scene, T_world_cam, K, size, seed, grid=grid)
        srgb = linear_to_srgb8(linear * self.exposure_gain(linear))
        if grid is None:
            return srgb
        return expand_grid(srgb, *grid_pixels(size, grid), size)

    def render_ground_truth(self, scene, T_world_cam, K, size) -> GroundTruth:
        """Exact z-depth, target mask, instance map, camera-frame normals and object poses."""
        return ground_truth(self.mitsuba_scene(scene), scene, self.target_instances(scene),
                            T_world_cam, K, size, self.config.near_clip_m)
