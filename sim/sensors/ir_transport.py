"""Infrared light transport for the active-stereo sensor: a projector photon pass and a camera pass.

Mitsuba's integrators cannot carry a projected pattern camera → glass → wall → glass → projector
(docs/architecture.md#sensors), so the transport is split the way photon mapping splits it:

* **direct** light is computed exactly at every diffuse point the camera sees: the pattern value
  along the straight line to the projector, ``I·pattern·cos/d²``, if nothing (glass included) is in
  the way;
* **caustic** light (projector → one or more dielectric/mirror events → diffuse surface) comes from a
  photon pass: photons leave only through the lit pattern pixels whose first hit is glass or a
  mirror, are refracted/reflected by Fresnel at each dielectric (Mitsuba's BSDF sampling), and their
  flux is accumulated as irradiance in ``texel_m``-sized surface texels (:class:`TexelMap`);
* the **camera pass** traces each camera sample through dielectrics and mirrors (Fresnel choice per
  sample) to its first diffuse hit and reads ``albedo/π · (direct + caustic + ambient)`` there.

The documented cheap variant (``straight=True``) skips the photon pass and lets the direct light
pass straight through glass, dimmed by (1 − F)·tint at each surface (no refraction of the pattern).
Diffuse inter-reflection of the pattern is ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.sensors import tracing
from sim.jit import to_dr_points
from sim.sensors.pattern import DotPattern

_LAYER_TEXELS = 8  # texel-layer thickness along the dominant normal axis, in texels
_LAYER_OFFSET = 0.3713


@dataclass(frozen=True)
class Projector:
    """The pattern projector: pose ``T_world_proj`` (OpenCV axes), slide and intensity (W/sr)."""

    T_world_proj: np.ndarray
    pattern: DotPattern
    intensity: float = 1.0

    @property
    def origin(self) -> np.ndarray:
        return self.T_world_proj[:3, 3]

    def to_local(self, p_world: np.ndarray) -> np.ndarray:
        return tracing.rotate(self.T_world_proj[:3, :3].T, p_world - self.origin)


class TexelMap:
    """Irradiance (W/m²) stored per surface texel, keyed by the dominant axis of the normal.

    A texel is a ``texel_m`` square on the coordinate plane most perpendicular to the normal (in a
    layer ``8·texel_m`` thick along that axis); its surface area is ``texel_m² / |n_axis|``.
    """

    def __init__(self, keys: np.ndarray, irradiance: np.ndarray, texel_m: float,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None):
        self.keys = keys
        self.irradiance = irradiance
        self.texel_m = texel_m
        self.bounds = bounds  # (min, max) corner of the photon hits, to skip far-away queries

    @staticmethod
    def _keys(p: np.ndarray, n: np.ndarray, texel_m: float) -> tuple[np.ndarray, np.ndarray]:
        a = np.argmax(np.abs(n), axis=1)
        rows = np.arange(len(p))
        pb, pc = p[rows, (a + 1) % 3], p[rows, (a + 2) % 3]
        ib = np.floor(pb / texel_m).astype(np.int64) + (1 << 20)
        ic = np.floor(pc / texel_m).astype(np.int64) + (1 << 20)
        # layer boundaries are offset from round coordinates so that planes such as the table top
        # (z = 0) do not straddle two layers through rounding
        layer = np.floor(p[rows, a] / (_LAYER_TEXELS * texel_m) + _LAYER_OFFSET).astype(np.int64) + (1 << 15)
        keys = (a.astype(np.int64) << 58) | (layer << 42) | (ib << 21) | ic
        return keys, np.abs(n[rows, a])

    @classmethod
    def build(cls, p: np.ndarray, n: np.ndarray, flux: np.ndarray, texel_m: float) -> "TexelMap":
        """Accumulate photon flux (W) landing at points ``p`` (N×3) with normals ``n`` (N×3)."""
        if len(p) == 0:
            return cls(np.zeros(0, np.int64), np.zeros(0), texel_m)
        keys, cos_axis = cls._keys(p, n, texel_m)
        uniq, inv = np.unique(keys, return_inverse=True)
        flux_sum = np.bincount(inv, weights=flux, minlength=len(uniq))
        mean_cos = np.bincount(inv, weights=cos_axis, minlength=len(uniq)) / np.bincount(inv, minlength=len(uniq))
        pad = _LAYER_TEXELS * texel_m
        return cls(uniq, flux_sum * mean_cos / texel_m**2, texel_m, (p.min(axis=0) - pad, p.max(axis=0) + pad))

    def lookup(self, p: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Irradiance (W/m²) at points ``p`` with normals ``n``; 0 where no photon landed."""
        out = np.zeros(len(p))
        if len(self.keys) == 0 or len(p) == 0:
            return out
        near = np.nonzero(np.all((p >= self.bounds[0]) & (p <= self.bounds[1]), axis=1))[0]
        keys, _ = self._keys(p[near], n[near], self.texel_m)
        idx = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        out[near] = np.where(self.keys[idx] == keys, self.irradiance[idx], 0.0)
        return out


def _pixel_dirs(K: np.ndarray, u: np.ndarray, v: np.ndarray, R_world_cam: np.ndarray) -> np.ndarray:
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    return tracing.rotate(R_world_cam, np.stack([x * inv, y * inv, inv], axis=1))


def photon_pass(scene, projector: Projector, photons_per_pixel: int, texel_m: float,
                rng: np.random.Generator, max_bounces: int = 8, max_photons: int = 400_000,
                threshold: float = 0.02) -> tuple[TexelMap, int]:
    """Trace caustic photons from the projector; returns the texel map and the number of photons.

    Photons leave through the lit pattern pixels (value > ``threshold``) whose centre ray first
    hits a dielectric or mirror, ``photons_per_pixel`` each, jittered inside the pixel; if that
    exceeds ``max_photons`` fewer photons per pixel (at least one, then a random subset of the
    pixels, with their flux scaled up to stay unbiased) are used.
    """
    pat = projector.pattern
    vs, us = np.nonzero(pat.image > threshold)
    R = projector.T_world_proj[:3, :3]
    centre = np.broadcast_to(projector.origin, (len(us), 3))
    dirs = _pixel_dirs(pat.K, us.astype(float), vs.astype(float), R)
    first = tracing.surface_kind(scene, centre, dirs)
    keep = (first == tracing.DIELECTRIC) | (first == tracing.SPECULAR)
    us, vs = us[keep], vs[keep]
    per_pixel = int(max(1, min(photons_per_pixel, max_photons // max(len(us), 1))))
    scale = 1.0 / per_pixel
    if len(us) * per_pixel > max_photons:
        pick = np.sort(rng.choice(len(us), size=max_photons, replace=False))
        scale *= len(us) / max_photons
        us, vs = us[pick], vs[pick]
    us, vs = np.repeat(us, per_pixel), np.repeat(vs, per_pixel)
    n_ph = len(us)
    if n_ph == 0:
        return TexelMap.build(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), texel_m), 0
    u = us + rng.random(n_ph) - 0.5
    v = vs + rng.random(n_ph) - 0.5
    flux = projector.intensity * pat.sample(u, v) * pat.pixel_solid_angle(u, v) * scale
    o = np.repeat(projector.origin[None], n_ph, axis=0)
    d = _pixel_dirs(pat.K, u, v, R)
    got_p, got_n, got_f = [], [], []
    for bounce in range(max_bounces):
        h = tracing.intersect(scene, o, d, rng, importance=True, albedo=False)
        diff = h.kind == tracing.DIFFUSE
        if bounce > 0:  # direct light (no specular event yet) is computed exactly by the camera pass
            got_p.append(h.p[diff]), got_n.append(h.n[diff]), got_f.append(flux[diff])
        new_dir, new_w, cont = _specular_choice(h, rng)
        o = tracing.offset_origin(h.p[cont], h.n[cont], new_dir[cont])
        d, flux = new_dir[cont], flux[cont] * new_w[cont]
        if len(o) <= tracing.MIN_ALIVE_FRACTION * n_ph:
            break
    texels = TexelMap.build(np.concatenate(got_p), np.concatenate(got_n), np.concatenate(got_f), texel_m)
    return texels, n_ph


def _specular_choice(h: tracing.Hits, rng: np.random.Generator):
    """Pick reflection (probability F) or refraction per ray; returns (dir, weight, continue mask)."""
    refl = (h.kind == tracing.SPECULAR) | (rng.random(len(h.kind)) < h.fresnel)
    new_dir = np.where(refl[:, None], h.refl_dir, h.refr_dir)
    new_w = np.where(refl, h.refl_w, h.refr_w)
    cont = ((h.kind == tracing.DIELECTRIC) | (h.kind == tracing.SPECULAR)) & (new_w > 0)
    return new_dir, new_w, cont


def direct_irradiance(scene, projector: Projector, p: np.ndarray, n: np.ndarray, straight: bool) -> np.ndarray:
    """Irradiance (W/m²) from the projector along the straight line at points ``p`` (normals ``n``).

    Evaluated in one Dr.Jit kernel (pattern lookup with a bilinear texture, shadow rays).
    """
    if len(p) == 0:
        return np.zeros(0)
    mi = tracing.ensure_variant()
    import drjit as dr

    pat = projector.pattern
    P, N = to_dr_points(mi, p), to_dr_points(mi, n)
    # The pose enters as opaque values (kernel parameters): as literals, every new projector pose
    # compiled new LLVM kernels (the D435's LLVM time was most of its capture).
    o = dr.opaque(mi.Point3f, [float(c) for c in projector.origin])
    v = o - P
    dist = dr.norm(v)
    cos = dr.dot(N, v) / dr.maximum(dist, 1e-12)
    R = [[dr.opaque(mi.Float, float(x)) for x in row] for row in projector.T_world_proj[:3, :3]]
    rel = P - o
    loc = [R[0][i] * rel.x + R[1][i] * rel.y + R[2][i] * rel.z for i in range(3)]  # R^T (p − o)
    z = dr.maximum(loc[2], 1e-9)
    u = float(pat.K[0, 0]) * loc[0] / z + float(pat.K[0, 2])
    w_px, h_px = pat.size
    vv = float(pat.K[1, 1]) * loc[1] / z + float(pat.K[1, 2])
    inside = (loc[2] > 1e-9) & (u >= -0.5) & (u <= w_px - 0.5) & (vv >= -0.5) & (vv <= h_px - 0.5)
    value = _texture(mi, pat).eval(mi.Point2f((u + 0.5) / w_px, (vv + 0.5) / h_px))[0]
    e = dr.select(inside & (cos > 0), projector.intensity * value * cos / dr.square(dr.maximum(dist, 1e-6)), 0.0)
    side = dr.select(dr.dot(N, v) >= 0, 1.0, -1.0)
    start = P + N * (side * tracing.RAY_EPS_M)
    to_o = o - start
    d_len = dr.norm(to_o)
    ray = mi.Ray3f(start, to_o / d_len)
    ray.maxt = dr.maximum(d_len - 2 * tracing.RAY_EPS_M, 0.0)
    blocked = scene.ray_test(ray, e > 0)
    dr.eval(e, blocked)
    e_np = np.asarray(e, dtype=np.float64)
    blocked_np = np.asarray(blocked, dtype=bool) & (e_np > 0)
    out = np.where(blocked_np, 0.0, e_np)
    if straight and blocked_np.any():  # the cheap variant: light passes glass on a straight line
        idx = np.nonzero(blocked_np)[0]
        origin = np.broadcast_to(projector.origin, (len(idx), 3))
        out[idx] = e_np[idx] * tracing.straight_transmittance(scene, p[idx], n[idx], origin)
    return out


_TEXTURES: dict = {}


def _texture(mi, pattern: DotPattern):
    """A bilinear Dr.Jit texture of the slide (cached per slide object)."""
    key = id(pattern.image)
    tex = _TEXTURES.get(key)
    if tex is None or tex[0] is not pattern.image:
        tex = (pattern.image, mi.Texture2f(mi.TensorXf(np.ascontiguousarray(pattern.image[..., None]))))
        _TEXTURES.clear()
        _TEXTURES[key] = tex
    return tex[1]


def camera_pass(scene, T_world_cams: list[np.ndarray], K: np.ndarray, size: tuple[int, int], spp: int,
                projector: Projector, texels: TexelMap | None, ambient: float,
                rng: np.random.Generator, max_bounces: int = 8) -> list[np.ndarray]:
    """Render the IR radiance images (H×W float64, arbitrary units) seen by pinhole cameras.

    All cameras are traced in one batch (fewer, larger Mitsuba calls).

    Args:
        T_world_cams: 4×4 camera poses (OpenCV axes); K: 3×3 intrinsics at ``size`` = (w, h).
        spp: samples per pixel (a square number): the centres of an s×s grid of sub-pixel cells,
            not jittered, so that a slide prefiltered to the cell footprint
            (:func:`sim.sensors.pattern.box_prefilter`) gives each cell's integral of the pattern.
        texels: caustic irradiance from :func:`photon_pass`; ``None`` uses the straight-line variant.
        ambient: uniform ambient irradiance (W/m²) added on every diffuse surface.
    """
    w, h = size
    s = int(round(math.sqrt(spp)))
    n_pix = w * h
    pix1 = np.repeat(np.arange(n_pix), s * s)
    sub = np.tile(np.arange(s * s), n_pix)
    o_parts, d_parts = [], []
    for T in T_world_cams:
        u = (pix1 % w) - 0.5 + ((sub % s) + 0.5) / s
        v = (pix1 // w) - 0.5 + ((sub // s) + 0.5) / s
        d_parts.append(_pixel_dirs(K, u, v, T[:3, :3]))
        o_parts.append(np.repeat(T[:3, 3][None], len(pix1), axis=0))
    pix = np.concatenate([pix1 + c * n_pix for c in range(len(T_world_cams))])
    o, d = np.concatenate(o_parts), np.concatenate(d_parts)
    weight = np.ones(len(pix))
    radiance = np.zeros(len(pix))
    alive = np.arange(len(pix))
    for _ in range(max_bounces):
        hit = tracing.intersect(scene, o, d, rng)
        diff = np.nonzero(hit.kind == tracing.DIFFUSE)[0]
        p, n = hit.p[diff], hit.n[diff]
        e = direct_irradiance(scene, projector, p, n, straight=texels is None) + ambient
        if texels is not None:
            e = e + texels.lookup(p, n)
        radiance[alive[diff]] = weight[diff] * hit.albedo[diff] / math.pi * e
        new_dir, new_w, cont = _specular_choice(hit, rng)
        o = tracing.offset_origin(hit.p[cont], hit.n[cont], new_dir[cont])
        d, weight, alive = new_dir[cont], weight[cont] * new_w[cont], alive[cont]
        if len(alive) <= tracing.MIN_ALIVE_FRACTION * len(pix):
            break
    img = np.bincount(pix, weights=radiance, minlength=len(T_world_cams) * n_pix) / (s * s)
    return [img[c * n_pix:(c + 1) * n_pix].reshape(h, w) for c in range(len(T_world_cams))]
