"""The Mitsuba renderer of scenes: path-traced RGB and exact ground truth per viewpoint."""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from collections.abc import Callable, Mapping

import numpy as np

from sim.mitsuba_setup import ensure_variant
from sim.render.camera import check_camera, sensor_dict
from sim.render.config import INTEGRATORS, RenderConfig
from sim.render.denoise import denoise
from sim.render.ground_truth import GroundTruth, ground_truth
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

    The last two loaded Mitsuba scenes are cached (a capture needs a state lit for RGB and ground
    truth and unlit for the IR sensors), so rendering many views of one scene loads each once.
    """

    #: Loaded scenes kept: one state lit and unlit.
    CACHE_SIZE = 2

    def __init__(self, config: RenderConfig | None = None, objects=None) -> None:
        self.config = config or RenderConfig()
        self._lookup = _make_lookup(objects)
        self._cached: OrderedDict[str, object] = OrderedDict()  # key -> mi.Scene, most recent last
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
        """
        key = hashlib.sha1((scene.to_json_str() + str(include_lights)).encode()).hexdigest()
        if key in self._cached:
            self._cached.move_to_end(key)
            return self._cached[key]
        # optimize=False: Mitsuba would otherwise merge meshes sharing a BSDF into one shape,
        # losing the per-object shape ids the instance map needs.
        mi_scene = self.mi.load_dict(scene_dict(scene, self._lookup, include_lights), optimize=False)
        self._cached[key] = mi_scene
        while len(self._cached) > self.CACHE_SIZE:
            self._cached.popitem(last=False)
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
        linear = np.nan_to_num(img[..., :3], nan=0.0, posinf=0.0)
        if cfg.firefly_ratio is not None:
            linear = remove_fireflies(linear, cfg.firefly_ratio, cfg.firefly_floor)
        if not features:
            return linear, None, None
        return linear, img[..., 3:6], img[..., 6:9]

    def render_linear(self, scene, T_world_cam, K, size, seed: int = 0) -> np.ndarray:
        """Linear RGB radiance, (H, W, 3) float32, before exposure and gamma: the path-traced
        image of :meth:`render_features`, denoised when ``config.denoised``."""
        linear, albedo, normal = self.render_features(scene, T_world_cam, K, size, seed,
                                                      features=self.config.denoised)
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

    def render_rgb(self, scene, T_world_cam, K, size, seed: int = 0) -> np.ndarray:
        """The colour image of a view: (H, W, 3) uint8 sRGB.

        Args:
            scene: a :class:`sim.scene.Scene`.
            T_world_cam: 4×4 camera pose, OpenCV axes (x right, y down, z forward).
            K: 3×3 pinhole intrinsics at ``size``; size: (width, height) pixels.
            seed: sampler seed (same seed -> same image).
        """
        linear = self.render_linear(scene, T_world_cam, K, size, seed)
        return linear_to_srgb8(linear * self.exposure_gain(linear))

    def render_ground_truth(self, scene, T_world_cam, K, size) -> GroundTruth:
        """Exact z-depth, target mask, instance map, camera-frame normals and object poses."""
        return ground_truth(self.mitsuba_scene(scene), scene, self.target_instances(scene),
                            T_world_cam, K, size, self.config.near_clip_m)
