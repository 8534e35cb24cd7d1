"""An L515-like time-of-flight depth sensor.

Each pixel's laser beam (``subpixels``² sub-rays over the pixel footprint) is traced through the
Mitsuba scene. At every dielectric surface the path splits into a Fresnel-weighted reflection and a
transmission (refraction bends the path, and the optical path inside glass counts ``n`` times);
mirrors reflect; a diffuse surface returns light along the same path. A return's strength is
``w² · albedo · cosθ / L²`` (w: one-way power factor of the path, L: unfolded geometric length in
metres); its range is the optical path length. Each sub-ray reports its strongest return; a pixel
reports the strength-weighted mean range of its sub-rays (mixed pixels at depth edges), converted
to z-depth along the pixel ray, with Gaussian noise ``noise_1m_m / sqrt(strength)`` (shot-noise
limited: ∝ z at a fixed albedo, ≈ 2.5 mm at 1 m on white, ≈ 2 cm at 9 m). No return (depth 0)
when the mean strength is below ``min_signal`` (very dark surfaces, far away; the default matches
the L515's 9 m range at 95 % reflectivity), at incidence angles beyond ``max_incidence_deg``, or
when the range is outside [min_range_m, max_range_m].

The emitter and receiver are taken to sit at the colour camera's centre (the real L515's few-mm
offset is ignored). A specular glint straight back from a glass surface is not modelled.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim.sensors import tracing
from sim.sensors.output import SensorOutput, check_capture_args, check_reread_args
from sim.sensors.references import trace_references


@dataclass(frozen=True)
class ToFConfig:
    """Configuration of :class:`TimeOfFlightSensor` (defaults: L515-like)."""

    subpixels: int = 2
    min_range_m: float = 0.25
    max_range_m: float = 9.0
    min_signal: float = 0.012  # L515 spec: 9 m at 95 % reflectivity, 3.9 m at 15 % (ρ/L² ≈ 0.01–0.012)
    max_incidence_deg: float = 80.0
    noise_1m_m: float = 0.0025
    max_events: int = 6
    min_weight: float = 0.02  # weaker paths (w² < 4e-4) can never beat min_signal at >= 0.25 m
    references: bool = True

    def __post_init__(self):
        if self.subpixels < 1:
            raise ValueError(f"subpixels must be at least 1, got {self.subpixels}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if not 0 < self.max_incidence_deg <= 90:
            raise ValueError(f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg}")
        if self.min_signal <= 0 or self.noise_1m_m < 0:
            raise ValueError("min_signal must be positive and noise_1m_m non-negative")
        if self.max_events < 1 or not 0 < self.min_weight < 1:
            raise ValueError("max_events must be >= 1 and min_weight in (0, 1)")


def trace_returns(scene, o: np.ndarray, d: np.ndarray, max_events: int, min_weight: float, min_cos: float = 0.0):
    """All returns of N beams: (beam index, strength, optical range in m), each (M,).

    A diffuse surface hit at an incidence cosine below ``min_cos`` returns nothing (the stretched
    footprint smears the pulse).
    """
    beam = np.arange(len(o))
    w = np.ones(len(o))
    opt = np.zeros(len(o))
    geo = np.zeros(len(o))
    n_med = np.ones(len(o))
    got = ([], [], [])
    n_beams = len(o)
    for _ in range(max_events + 1):
        if len(beam) <= tracing.MIN_ALIVE_FRACTION * n_beams:
            break
        h = tracing.intersect(scene, o, d)
        opt_hit, geo_hit = opt + h.t * n_med, geo + h.t
        diff = h.kind == tracing.DIFFUSE
        cos = np.abs(np.einsum("ij,ij->i", h.n[diff], d[diff]))
        cos = np.where(cos >= min_cos, cos, 0.0)
        got[0].append(beam[diff])
        got[1].append(w[diff] ** 2 * h.albedo[diff] * cos / np.maximum(geo_hit[diff], 1e-3) ** 2)
        got[2].append(opt_hit[diff])
        glass, mirror = h.kind == tracing.DIELECTRIC, h.kind == tracing.SPECULAR
        refl = glass | mirror
        refl_w = w * h.refl_w * np.where(glass, h.fresnel, 1.0)
        refr_w = w * h.refr_w * (1.0 - h.fresnel)
        keep_r, keep_t = refl & (refl_w > min_weight), glass & (refr_w > min_weight)
        new_d = np.concatenate([h.refl_dir[keep_r], h.refr_dir[keep_t]])
        p = np.concatenate([h.p[keep_r], h.p[keep_t]])
        n = np.concatenate([h.n[keep_r], h.n[keep_t]])
        o = tracing.offset_origin(p, n, new_d)
        d = new_d
        beam = np.concatenate([beam[keep_r], beam[keep_t]])
        w = np.concatenate([refl_w[keep_r], refr_w[keep_t]])
        opt = np.concatenate([opt_hit[keep_r], opt_hit[keep_t]])
        geo = np.concatenate([geo_hit[keep_r], geo_hit[keep_t]])
        n_med = np.concatenate([n_med[keep_r], (n_med * h.eta)[keep_t]])
    return tuple(np.concatenate(g) if g else np.zeros(0) for g in got)


def strongest_per_beam(beam: np.ndarray, strength: np.ndarray, rng_m: np.ndarray, n_beams: int):
    """(n_beams,) strength and range of each beam's strongest return (0 where none); of equal
    strengths, the first return's range.

    Unbuffered ufunc scatters instead of a sort: the same answer, ~10x faster on the ~1.5 M returns
    of a 640x360 frame.
    """
    s_out = np.zeros(n_beams)
    np.maximum.at(s_out, beam, strength)
    win = np.flatnonzero(strength == s_out[beam])
    first = np.full(n_beams, len(beam))
    np.minimum.at(first, beam[win], win)
    has = first < len(beam)
    r_out = np.zeros(n_beams)
    r_out[has] = rng_m[first[has]]
    return s_out, r_out


class TimeOfFlightSensor:
    """L515-like ToF: ``capture(scene, T_world_cam, K, (w, h), seed) -> SensorOutput``."""

    def __init__(self, config: ToFConfig = ToFConfig()):
        self.config = config

    def capture(self, scene, T_world_cam: np.ndarray, K: np.ndarray, size: tuple[int, int], seed: int) -> SensorOutput:
        """Simulate one depth frame (h×w float32 z-depth in metres, 0 = no return) for the colour camera.

        ``amplitude`` in the output is the pixel's mean return strength; ``timings_s`` has
        ``tracing`` and ``references``.
        """
        T_world_cam, K, size = check_capture_args(scene, T_world_cam, K, size, seed)
        c = self.config
        w, h = size
        s = c.subpixels
        t0 = time.perf_counter()
        pix = np.repeat(np.arange(w * h), s * s)
        sub = np.tile(np.arange(s * s), w * h)
        u = (pix % w) - 0.5 + ((sub % s) + 0.5) / s
        v = (pix // w) - 0.5 + ((sub // s) + 0.5) / s
        x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
        inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
        d = tracing.rotate(T_world_cam[:3, :3], np.stack([x * inv, y * inv, inv], axis=1))
        o = np.repeat(T_world_cam[:3, 3][None], len(pix), axis=0)
        beam, strength, rng_m = trace_returns(scene, o, d, c.max_events, c.min_weight,
                                              float(np.cos(np.radians(c.max_incidence_deg))))
        s_b, r_b = strongest_per_beam(beam, strength, rng_m, len(pix))
        total = np.bincount(pix, weights=s_b, minlength=w * h)
        rng_pix = np.bincount(pix, weights=s_b * r_b, minlength=w * h) / np.maximum(total, 1e-30)
        amp = total / (s * s)
        timings = {"tracing": time.perf_counter() - t0}
        refs = None
        if c.references:
            t0 = time.perf_counter()
            refs = trace_references(scene, T_world_cam, K, size)
            timings["references"] = time.perf_counter() - t0
        return self._read((rng_pix, amp), K, size, seed, refs, timings)

    def reread(self, previous: SensorOutput, K: np.ndarray, size: tuple[int, int], seed: int) -> SensorOutput:
        """Another frame of the scene ``previous`` saw, with new noise: its per-pixel range and
        strength (``signal``) read again with the noise of ``seed``; the references are ``previous``'s."""
        check_reread_args(previous, size, "TimeOfFlightSensor capture (its signal is range and strength)")
        return self._read(previous.signal, np.asarray(K, dtype=np.float64), size, seed, previous.references, {})

    def _read(self, signal: tuple, K: np.ndarray, size: tuple[int, int], seed: int, refs, timings: dict) -> SensorOutput:
        """The depth frame of a per-pixel range and strength: shot noise, the signal and range cuts,
        range to z-depth."""
        c = self.config
        w, h = size
        rng_pix, amp = signal
        gen = np.random.default_rng(seed)
        noisy = rng_pix + gen.standard_normal(w * h) * c.noise_1m_m / np.sqrt(np.maximum(amp, 1e-12))
        ok = (amp >= c.min_signal) & (rng_pix >= c.min_range_m) & (rng_pix <= c.max_range_m)
        xc = (np.arange(w) - K[0, 2]) / K[0, 0]
        yc = (np.arange(h) - K[1, 2]) / K[1, 1]
        cos_z = 1.0 / np.sqrt(1.0 + xc[None, :] ** 2 + yc[:, None] ** 2)
        depth = np.where(ok.reshape(h, w), np.clip(noisy.reshape(h, w), 0.0, None) * cos_z, 0.0).astype(np.float32)
        return SensorOutput(depth_m=depth, references=refs, timings_s=timings,
                            amplitude=amp.reshape(h, w).astype(np.float32), signal=(rng_pix, amp))
