"""A path tracer with transparent shadows (``"transcg_path"``), registered with Mitsuba.

Why: in a room lit by area lights, light reaching a diffuse surface through clear glass can only be
found by BSDF sampling (next-event shadow rays stop at the glass), so every pixel near or behind a
glass object collects rare, very bright samples — speckled images at 64 spp that need thousands of
samples to converge. Production renderers solve this with *transparent shadows*: shadow rays pass
through smooth dielectric (and perforated, null) surfaces, attenuated by each surface's
transmission weight (1 − Fresnel reflectance, times any tint), without bending. To keep the
estimator consistent, emission found by BSDF sampling after a diffuse vertex *and* through a delta
event is then not counted (the shadow ray already carried it), so caustics are approximated by the
straight-line attenuated shadow. Everything the camera sees through and in glass (refraction,
reflections, highlights) is traced exactly as by Mitsuba's ``path`` integrator.

Shadow rays stop at rough dielectrics (frosted glass), diffuse, plastic and metal surfaces: light
through frosted glass keeps being found by BSDF sampling and next-event estimation at the frosted
surface itself, as in the plain path tracer.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

NAME = "transcg_path"
#: What a shadow-ray hit needs for a BSDF sample: shading frame and texture coordinates.
_SHADOW_FLAGS = mi.RayFlags.Minimal | mi.RayFlags.UV | mi.RayFlags.ShadingFrame


def _mis(pdf_a, pdf_b):
    """Power heuristic (β = 2) weight of strategy a."""
    a2 = dr.square(pdf_a)
    return dr.detach(dr.select(pdf_a > 0, a2 / (a2 + dr.square(pdf_b)), 0.0))


class TransparentShadowPath(mi.SamplingIntegrator):
    """Unidirectional path tracer with NEE, MIS, Russian roulette and transparent shadows.

    Properties: ``max_depth`` (longest path, default 12), ``rr_depth`` (depth at which Russian
    roulette starts, default 3), ``shadow_crossings`` (most surfaces a shadow ray may pass, 8).
    """

    def __init__(self, props):
        super().__init__(props)
        self.max_depth = int(props.get("max_depth", 12))
        self.rr_depth = int(props.get("rr_depth", 3))
        self.shadow_crossings = int(props.get("shadow_crossings", 8))

    @dr.syntax
    def shadow_transmittance(self, scene, si, target, active):
        """Transmittance from ``si`` to the point ``target`` through smooth transmissive surfaces.

        Returns (transmittance spectrum, whether any surface was crossed).
        """
        ctx = mi.BSDFContext(mi.TransportMode.Importance,
                             mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.Null)
        T = mi.Spectrum(1.0)
        ray = si.spawn_ray_to(target)
        active = mi.Bool(active)
        crossed = mi.Bool(False)
        n = mi.UInt32(0)
        while active:
            hit = scene.ray_intersect(ray, ray_flags=_SHADOW_FLAGS, coherent=False, active=active)
            blocked = active & hit.is_valid()
            bs, weight = hit.bsdf(ray).sample(ctx, hit, 0.5, mi.Point2f(0.5), blocked)
            passes = (blocked & (bs.pdf > 0) & (n < self.shadow_crossings)
                      & (mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaTransmission)
                         | mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)))
            T[blocked] = dr.select(passes, T * weight, 0.0)
            crossed |= blocked
            active = passes & (dr.max(mi.unpolarized_spectrum(T)) > 0)
            ray = hit.spawn_ray_to(target)
            n += 1
        return T, crossed

    @dr.syntax
    def sample(self, scene, sampler, ray, medium=None, active=True):
        ctx = mi.BSDFContext()
        ray = mi.Ray3f(ray)
        active = mi.Bool(active)
        L = mi.Spectrum(0.0)
        beta = mi.Spectrum(1.0)
        eta = mi.Float(1.0)
        depth = mi.UInt32(0)
        valid = mi.Bool(False)
        prev_si = dr.zeros(mi.SurfaceInteraction3f)
        prev_pdf = mi.Float(1.0)
        prev_delta = mi.Bool(True)
        diffuse_seen = mi.Bool(False)  # a non-delta vertex before the previous one
        while active:
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=depth == 0, active=active)
            valid |= active & si.is_valid() & (depth == 0)

            # Emission hit by BSDF sampling; after diffuse + delta, the transparent shadow has it.
            ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
            em_pdf = scene.pdf_emitter_direction(prev_si, ds, ~prev_delta)
            w_hit = dr.select(prev_delta, dr.select(diffuse_seen, 0.0, 1.0), _mis(prev_pdf, em_pdf))
            L += beta * w_hit * ds.emitter.eval(si, active)

            active_next = active & si.is_valid() & (depth + 1 < self.max_depth)
            bsdf = si.bsdf(ray)

            # Next-event estimation with a transparent shadow ray.
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False, active_em)
            active_em &= ds.pdf != 0.0
            T, crossed = self.shadow_transmittance(scene, si, ds.p, active_em)
            bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), active_em)
            w_em = dr.select(ds.delta | crossed, 1.0, _mis(ds.pdf, bsdf_pdf))
            L[active_em] += beta * w_em * bsdf_val * em_weight * T

            # Continue the path by BSDF sampling.
            bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(), active_next)
            ray = si.spawn_ray(si.to_world(bs.wo))
            eta *= bs.eta
            beta *= bsdf_weight
            prev_si = dr.detach(si, True)
            prev_pdf = bs.pdf
            diffuse_seen |= ~prev_delta
            prev_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)

            beta_max = dr.max(mi.unpolarized_spectrum(beta))
            active_next &= beta_max != 0
            rr_prob = dr.minimum(beta_max * dr.square(eta), 0.95)
            rr_active = depth >= self.rr_depth
            beta[rr_active] *= dr.rcp(rr_prob)
            active_next &= ~rr_active | (sampler.next_1d() < rr_prob)
            depth += 1
            active = active_next
        return L, valid, []

    def aov_names(self):
        return []

    def to_string(self):
        return f"TransparentShadowPath[max_depth={self.max_depth}, rr_depth={self.rr_depth}]"


def register() -> None:
    """Register ``"transcg_path"`` with the active Mitsuba variant (idempotent)."""
    mi.register_integrator(NAME, lambda props: TransparentShadowPath(props))
