"""A path tracer with transparent shadows (``"transcg_path"``), registered with Mitsuba.

Why: in a room lit by area lights, light reaching a diffuse surface through clear glass can only be
found by BSDF sampling (next-event shadow rays stop at the glass), so every pixel near or behind a
glass object collects rare, very bright samples — speckled images at 64 spp that need thousands of
samples to converge. Production renderers solve this with *transparent shadows*: shadow rays pass
through transmissive surfaces — smooth and rough dielectrics, perforation holes — without bending,
each crossing weighted by a transmission-only BSDF sample ((1 − F)·tint for smooth glass, an
unbiased estimate of the directional transmittance for rough glass).

To keep the estimator consistent, events that pass light on (delta events, rough transmission) are
chained: emission that BSDF sampling finds after a scattering vertex followed only by such events
is not counted (that vertex's shadow ray carried it), and a rough dielectric does no next-event
estimation on its transmission side (BSDF sampling finds that light). Caustics are thereby
approximated by the straight-line attenuated shadow — too bright under frosted glass, whose real
transmission spreads out of the line. Everything the camera sees through and in glass
(refraction, reflections, highlights) is traced exactly as by Mitsuba's ``path`` integrator.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

NAME = "transcg_path"
#: What a shadow-ray hit needs for a BSDF sample: shading frame and texture coordinates.
_SHADOW_FLAGS = mi.RayFlags.Minimal | mi.RayFlags.UV | mi.RayFlags.ShadingFrame
#: Surface events a shadow ray passes through: smooth and rough transmission, perforation holes.
_PASS_FLAGS = mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.GlossyTransmission | mi.BSDFFlags.Null
#: The denoiser's feature channels (``denoise_aovs``), after the radiance's RGB: the albedo of the
#: first vertex that is not a perfect mirror or smooth glass, times the specular throughput up to
#: it (so the average over samples is Open Image Denoise's "Fresnel blend" of what is seen in and
#: through glass: refracted texture keeps its edges), 1 for frosted glass; the world-space shading
#: normal of the first hit (glass silhouettes stay sharp).
DENOISE_AOVS = ("albedo.R", "albedo.G", "albedo.B", "normal.X", "normal.Y", "normal.Z")


def _mis(pdf_a, pdf_b):
    """Power heuristic (β = 2) weight of strategy a."""
    a2 = dr.square(pdf_a)
    return dr.detach(dr.select(pdf_a > 0, a2 / (a2 + dr.square(pdf_b)), 0.0))


class TransparentShadowPath(mi.SamplingIntegrator):
    """Unidirectional path tracer with NEE, MIS, Russian roulette and transparent shadows.

    Properties: ``max_depth`` (longest path, default 12), ``rr_depth`` (depth at which Russian
    roulette starts, default 3), ``shadow_crossings`` (most surfaces a shadow ray may pass, 8),
    ``denoise_aovs`` (default False: also return the denoiser's albedo and normal, see
    :data:`DENOISE_AOVS`, from the same samples as the radiance).
    """

    def __init__(self, props):
        super().__init__(props)
        self.max_depth = int(props.get("max_depth", 12))
        self.rr_depth = int(props.get("rr_depth", 3))
        self.shadow_crossings = int(props.get("shadow_crossings", 8))
        self.denoise_aovs = bool(props.get("denoise_aovs", False))

    @dr.syntax
    def shadow_transmittance(self, scene, sampler, si, target, active):
        """Transmittance from ``si`` to the point ``target`` through transmissive surfaces.

        Each crossing multiplies by one transmission-only BSDF sample weight: exactly (1 − F)·tint
        for smooth glass, an unbiased estimate of the directional transmittance of a rough one
        (whose light is scattered out of the straight line). Returns (transmittance spectrum,
        whether any surface was crossed).
        """
        ctx = mi.BSDFContext(mi.TransportMode.Importance, _PASS_FLAGS)
        T = mi.Spectrum(1.0)
        ray = si.spawn_ray_to(target)
        active = mi.Bool(active)
        crossed = mi.Bool(False)
        n = mi.UInt32(0)
        while active:
            hit = scene.ray_intersect(ray, ray_flags=_SHADOW_FLAGS, coherent=False, active=active)
            blocked = active & hit.is_valid()
            bs, weight = hit.bsdf(ray).sample(ctx, hit, sampler.next_1d(blocked), sampler.next_2d(blocked), blocked)
            passes = (blocked & (bs.pdf > 0) & (n < self.shadow_crossings)
                      & (mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaTransmission)
                         | mi.has_flag(bs.sampled_type, mi.BSDFFlags.GlossyTransmission)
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
        prev_pass = mi.Bool(True)  # the last event passed light on (delta, or rough transmission)
        diffuse_seen = mi.Bool(False)  # a scattering vertex before the previous one
        albedo = mi.Color3f(0.0)
        normal = mi.Vector3f(0.0)
        albedo_open = mi.Bool(self.denoise_aovs)  # no albedo recorded yet on this path
        while active:
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=depth == 0, active=active)
            valid |= active & si.is_valid() & (depth == 0)

            # Emission hit by BSDF sampling; after a scattering vertex and passing events, the
            # transparent shadow ray of that vertex has it already.
            ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
            em_pdf = scene.pdf_emitter_direction(prev_si, ds, ~prev_pass)
            w_hit = dr.select(prev_pass, dr.select(diffuse_seen, 0.0, 1.0), _mis(prev_pdf, em_pdf))
            L += beta * w_hit * ds.emitter.eval(si, active)

            active_next = active & si.is_valid() & (depth + 1 < self.max_depth)
            bsdf = si.bsdf(ray)

            if self.denoise_aovs:
                first = active & si.is_valid() & (depth == 0)
                normal[first] = si.sh_frame.n
                rec = albedo_open & active & si.is_valid() & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                refl = dr.select(mi.has_flag(bsdf.flags(), mi.BSDFFlags.GlossyTransmission), mi.Color3f(1.0),
                                 mi.Color3f(bsdf.eval_diffuse_reflectance(si, rec)))
                albedo[rec] = dr.clip(mi.Color3f(mi.unpolarized_spectrum(beta)) * refl, 0.0, 1.0)
                albedo_open &= ~rec & active_next

            # Next-event estimation with a transparent shadow ray. Light through a rough
            # dielectric is left to BSDF sampling (its transmission passes light on, like glass).
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False, active_em)
            wo = si.to_local(ds.d)
            active_em &= (ds.pdf != 0.0) & (~mi.has_flag(bsdf.flags(), mi.BSDFFlags.GlossyTransmission)
                                            | (wo.z * si.wi.z > 0))
            T, crossed = self.shadow_transmittance(scene, sampler, si, ds.p, active_em)
            bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, wo, active_em)
            w_em = dr.select(ds.delta | crossed, 1.0, _mis(ds.pdf, bsdf_pdf))
            L[active_em] += beta * w_em * bsdf_val * em_weight * T

            # Continue the path by BSDF sampling.
            bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(), active_next)
            ray = si.spawn_ray(si.to_world(bs.wo))
            eta *= bs.eta
            beta *= bsdf_weight
            prev_si = dr.detach(si, True)
            prev_pdf = bs.pdf
            diffuse_seen |= ~prev_pass
            prev_pass = (mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                         | mi.has_flag(bs.sampled_type, mi.BSDFFlags.GlossyTransmission))

            beta_max = dr.max(mi.unpolarized_spectrum(beta))
            active_next &= beta_max != 0
            rr_prob = dr.minimum(beta_max * dr.square(eta), 0.95)
            rr_active = depth >= self.rr_depth
            beta[rr_active] *= dr.rcp(rr_prob)
            active_next &= ~rr_active | (sampler.next_1d() < rr_prob)
            depth += 1
            active = active_next
        aovs = [albedo.x, albedo.y, albedo.z, normal.x, normal.y, normal.z] if self.denoise_aovs else []
        return L, valid, aovs

    def aov_names(self):
        return list(DENOISE_AOVS) if self.denoise_aovs else []

    def to_string(self):
        return f"TransparentShadowPath[max_depth={self.max_depth}, rr_depth={self.rr_depth}]"


def register() -> None:
    """Register ``"transcg_path"`` with the active Mitsuba variant (idempotent)."""
    mi.register_integrator(NAME, lambda props: TransparentShadowPath(props))
