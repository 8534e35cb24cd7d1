"""Wavefront ray tracing on a Mitsuba scene for the sensor models.

Every function takes and returns numpy arrays (world frame, metres); Mitsuba (llvm variant: Dr.Jit
vectorised over all rays at once) does the intersections and the BSDF sampling. Surfaces are
classified by their BSDF flags into

* ``DIFFUSE`` (diffuse, twosided diffuse, plastic: anything with a diffuse lobe) — light stops here
  and is reflected with the BSDF's diffuse reflectance (mean over RGB, used as the IR albedo);
* ``DIELECTRIC`` (dielectric, roughdielectric, thindielectric: any transmission lobe) — Fresnel
  reflection and refraction;
* ``SPECULAR`` (conductor, roughconductor: reflection only, no diffuse lobe) — mirror-like;
* ``NONE`` (the ray left the scene).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.mitsuba_setup import ensure_variant
from sim.jit import channels, dr_float, gather_lanes, kernels, to_dr_points, to_numpy3

NONE, DIFFUSE, DIELECTRIC, SPECULAR = 0, 1, 2, 3
#: Offset (metres) used to start secondary rays off a surface.
RAY_EPS_M = 1e-4
#: Multi-bounce loops stop once fewer than this fraction of their rays is still bouncing (the rest,
#: rays trapped between glass surfaces, then count as black / no hit).
MIN_ALIVE_FRACTION = 1e-3


@dataclass(frozen=True)
class Hits:
    """Intersections of N rays (numpy, world frame).

    Attributes:
        kind: (N,) int8 surface class (NONE, DIFFUSE, DIELECTRIC, SPECULAR).
        t: (N,) float64 ray distance in metres (inf where kind == NONE).
        p: (N, 3) float64 hit points.
        n: (N, 3) float64 unit shading normals, flipped to face the incoming ray.
        albedo: (N,) float64 diffuse reflectance (DIFFUSE only, else 0).
        refl_dir, refl_w: (N, 3), (N,) reflected direction and its weight (DIELECTRIC/SPECULAR;
            for a dielectric the weight excludes the Fresnel factor).
        refr_dir, refr_w: (N, 3), (N,) refracted direction and the transmittance (DIELECTRIC).
        fresnel: (N,) Fresnel reflectance F of the surface for this ray (DIELECTRIC; 1 under total
            internal reflection).
        eta: (N,) relative index of refraction n_after / n_before of the refracted ray.
    """

    kind: np.ndarray
    t: np.ndarray
    p: np.ndarray
    n: np.ndarray
    albedo: np.ndarray
    refl_dir: np.ndarray
    refl_w: np.ndarray
    refr_dir: np.ndarray
    refr_w: np.ndarray
    fresnel: np.ndarray
    eta: np.ndarray


def make_rays(mi, origins: np.ndarray, dirs: np.ndarray, maxt: np.ndarray | None = None):
    """A Mitsuba ``Ray3f`` batch from (N,3) origins and unit directions (and optional max distances)."""
    ray = mi.Ray3f(to_dr_points(mi, origins), to_dr_points(mi, dirs, mi.Vector3f))
    if maxt is not None:
        ray.maxt = dr_float(mi, maxt)
    return ray


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Unpolarised Fresnel reflectance for incidence cosine ``cos_i`` > 0 and relative IOR ``eta``."""
    cos_i = np.clip(cos_i, 0.0, 1.0)
    sin_t2 = (1.0 - cos_i**2) / eta**2
    tir = sin_t2 >= 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin_t2, 0.0, 1.0))
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return np.where(tir, 1.0, 0.5 * (rs**2 + rp**2))


def intersect(scene, origins: np.ndarray, dirs: np.ndarray, rng: np.random.Generator | None = None,
              importance: bool = False, albedo: bool = True) -> Hits:
    """Intersect N rays with ``scene`` and evaluate what the sensor models need at each hit.

    Args:
        scene: a loaded ``mi.Scene``.
        origins, dirs: (N, 3) world-frame origins (m) and unit directions.
        rng: random numbers for the microfacet sampling of rough surfaces (smooth ones ignore it);
            ``None`` samples the lobe centre.
        importance: sample in importance (light) transport mode instead of radiance mode.
        albedo: evaluate the diffuse reflectance (``False`` leaves ``Hits.albedo`` at 0, faster).
    """
    mi = ensure_variant()
    n_rays = len(origins)
    if n_rays == 0:
        z3, z1 = np.zeros((0, 3)), np.zeros(0)
        return Hits(np.zeros(0, np.int8), z1, z3, z3, z1, z3, z1, z3, z1, z1, z1)
    k = kernels(mi, scene)
    si, flags_dr = k.trace(to_dr_points(mi, origins), to_dr_points(mi, dirs, mi.Vector3f))
    t = np.asarray(si.t, dtype=np.float64)
    kind = _kind(mi, np.asarray(flags_dr, dtype=np.int64), t != np.inf)  # as si.is_valid()
    n = to_numpy3(si.sh_frame.n)
    d = np.asarray(dirs, dtype=np.float64)
    cos_i = -np.einsum("ij,ij->i", n, d)
    n *= np.where(cos_i < 0, -1.0, 1.0)[:, None]
    rho = np.zeros(n_rays)
    diff_idx = np.nonzero(kind == DIFFUSE)[0] if albedo else np.zeros(0, np.int64)
    if len(diff_idx):  # evaluate BSDFs only where needed: gather those lanes first
        rho[diff_idx] = channels(k.albedo(gather_lanes(mi, si, diff_idx))).mean(0)
    spec_idx = np.nonzero((kind == DIELECTRIC) | (kind == SPECULAR))[0]
    spec = _sample_specular(mi, k, si, spec_idx, kind, n, np.abs(cos_i), rng, importance)
    return Hits(kind=kind, t=np.where(kind != NONE, t, np.inf), p=to_numpy3(si.p), n=n, albedo=rho, **spec)


def _kind(mi, flags: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(N,) int8 surface class from the hit BSDFs' flags and the hit mask."""
    kind = np.full(len(flags), SPECULAR, np.int8)
    kind[(flags & int(mi.BSDFFlags.DiffuseReflection)) != 0] = DIFFUSE
    kind[(flags & int(mi.BSDFFlags.Transmission)) != 0] = DIELECTRIC
    kind[~valid] = NONE
    return kind


def surface_kind(scene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N,) int8 class of the surface each ray hits first (``Hits.kind`` of :func:`intersect`),
    from a preliminary intersection only (no hit point, normal or BSDF evaluation)."""
    mi = ensure_variant()
    if len(origins) == 0:
        return np.zeros(0, np.int8)
    valid, flags = kernels(mi, scene).classify(to_dr_points(mi, origins), to_dr_points(mi, dirs, mi.Vector3f))
    return _kind(mi, np.asarray(flags, dtype=np.int64), np.asarray(valid, dtype=bool))


def _sample_specular(mi, k, si, idx, kind, n, abs_cos, rng, importance) -> dict:
    """Reflected/refracted directions, weights, Fresnel and eta for the lanes ``idx`` (rest zero)."""
    n_rays = len(kind)
    out = {"refl_dir": np.zeros((n_rays, 3)), "refl_w": np.zeros(n_rays), "refr_dir": np.zeros((n_rays, 3)),
           "refr_w": np.zeros(n_rays), "fresnel": np.zeros(n_rays), "eta": np.ones(n_rays)}
    if len(idx) == 0:
        return out
    u2 = rng.random((len(idx), 2), dtype=np.float32) if rng is not None else np.full((len(idx), 2), 0.5, np.float32)
    s2 = mi.Point2f(dr_float(mi, u2[:, 0]), dr_float(mi, u2[:, 1]))
    wo_r, wo_t, w_r, w_t, eta_t = k.sample(gather_lanes(mi, si, idx), s2, bool(importance))
    refl_dir, refr_dir = to_numpy3(wo_r), to_numpy3(wo_t)
    glass = kind[idx] == DIELECTRIC
    eta = np.asarray(eta_t, dtype=np.float64)
    eta = np.where(eta > 0, eta, 1.0)
    refracted = glass & (np.einsum("ij,ij->i", refr_dir, n[idx]) < 0)  # the transmission sample crossed
    fres = np.where(refracted, fresnel_dielectric(abs_cos[idx], eta), 1.0)
    out["refl_dir"][idx] = refl_dir
    out["refl_w"][idx] = _finite(channels(w_r).mean(axis=0))
    out["refr_dir"][idx] = refr_dir
    out["refr_w"][idx] = np.where(refracted, _finite(channels(w_t).mean(axis=0)), 0.0)
    out["fresnel"][idx] = np.where(glass, fres, 0.0)
    out["eta"][idx] = np.where(refracted, eta, 1.0)
    return out


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Apply a 3×3 matrix to N×3 row vectors (R @ v_i) without numpy's slow small-matmul path."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([R[0, 0] * x + R[0, 1] * y + R[0, 2] * z,
                     R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
                     R[2, 0] * x + R[2, 1] * y + R[2, 2] * z], axis=1)


def _finite(x: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(x), x, 0.0)


def offset_origin(p: np.ndarray, n: np.ndarray, new_dir: np.ndarray) -> np.ndarray:
    """Start points for rays leaving surface points ``p`` (normals ``n``) along ``new_dir``."""
    side = np.where(np.einsum("ij,ij->i", n, new_dir) >= 0, 1.0, -1.0)
    return p + n * (side * RAY_EPS_M)[:, None]


def occluded(scene, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """(N,) bool: whether anything (glass included) lies between each pair of points."""
    mi = ensure_variant()
    if len(p_from) == 0:
        return np.zeros(0, bool)
    v = p_to - p_from
    dist = np.linalg.norm(v, axis=1)
    d = v / np.maximum(dist, 1e-12)[:, None]
    ray = make_rays(mi, p_from, d, np.maximum(dist - 2 * RAY_EPS_M, 0.0))
    return np.asarray(scene.ray_test(ray), dtype=bool)


def straight_transmittance(scene, p_from: np.ndarray, n_from: np.ndarray, p_to: np.ndarray,
                           max_surfaces: int = 8) -> np.ndarray:
    """(N,) fraction of light passing straight from ``p_from`` to ``p_to``.

    Opaque surfaces on the segment give 0; each dielectric surface multiplies by (1 − F)·tint with no
    change of direction (the documented cheap approximation of docs/architecture.md#sensors).
    """
    v = p_to - p_from
    dist = np.linalg.norm(v, axis=1)
    d = v / np.maximum(dist, 1e-12)[:, None]
    trans = np.ones(len(p_from))
    origin = offset_origin(p_from, n_from, d)
    remaining = dist.copy()
    alive = np.arange(len(p_from))
    for _ in range(max_surfaces):
        if len(alive) == 0:
            break
        h = intersect(scene, origin[alive], d[alive], importance=True, albedo=False)
        reached = h.t >= remaining[alive] - 2 * RAY_EPS_M
        opaque = ~reached & (h.kind != DIELECTRIC)
        trans[alive[opaque]] = 0.0
        glass = ~reached & (h.kind == DIELECTRIC)
        trans[alive[glass]] *= (1.0 - h.fresnel[glass]) * h.refr_w[glass]
        idx = alive[glass]
        origin[idx] = h.p[glass] + d[idx] * RAY_EPS_M
        remaining[idx] -= h.t[glass] + RAY_EPS_M
        alive = idx
    trans[alive] = 0.0  # still inside a stack of more than max_surfaces surfaces
    return trans
