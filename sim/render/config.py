"""Render configuration: quality presets and integrator settings (frozen, validated)."""

from __future__ import annotations

from dataclasses import dataclass

_SAMPLERS = ("stratified", "independent")
#: Light transport: ``transparent_shadows`` (sim.render.integrator: shadow rays pass clear glass,
#: no caustic speckle) or Mitsuba's plain ``path`` tracer.
INTEGRATORS = {"transparent_shadows": "transcg_path", "path": "path"}
#: Quality presets: (samples per pixel, sampler, denoise). ``stratified`` rounds spp up to a square.
#: 4 spp denoised by Open Image Denoise ("fast") is closer to the 512-spp reference than 12 spp
#: raw (the old default) at half its time, 2 spp denoised closer than both old presets at a third
#: (scripts/bench_render_noise.py, 320×180 cluttered scene, RMSE on the 8-bit scale: 9.5 and 11.1
#: vs 12.6; on the glass mask 17.1 and 19.8 vs 21.9; docs/rendering.md).
PRESETS = {"default": (4, "independent", True), "preview": (2, "independent", True)}


@dataclass(frozen=True)
class RenderConfig:
    """How the Mitsuba renderer samples and exposes an image.

    Attributes:
        quality: ``"default"`` (4 spp, denoised) or ``"preview"`` (2 spp, denoised).
        spp: samples per pixel; ``None`` takes the preset's value.
        sampler: ``"stratified"`` or ``"independent"``; ``None`` takes the preset's value.
        integrator: ``"transparent_shadows"`` (default) or ``"path"`` (see ``INTEGRATORS``).
        max_depth: longest light path (hollow glass needs >= 4 interfaces per object).
        rr_depth: path depth at which Russian roulette starts (early: the closed room would
            otherwise keep every diffuse path alive to max_depth).
        exposure: linear multiplier before the sRGB curve; ``None`` = automatic (the median
            luminance is mapped to ``auto_exposure_target``, the gain clipped to
            ``auto_exposure_range``).
        auto_exposure_target: target median luminance (linear) of the automatic exposure.
        auto_exposure_range: (min, max) gain of the automatic exposure.
        near_clip_m: sensor near clip plane, metres.
        firefly_ratio: a pixel whose luminance exceeds this many times its 3×3 median (plus
            ``firefly_floor``) is replaced by that median (removes caustic fireflies of the path
            tracer); ``None`` disables the filter.
        firefly_floor: absolute linear luminance added to the median in that test.
        denoise: denoise the radiance with Intel Open Image Denoise (``sim.render.denoise``),
            guided by albedo and normals of the same samples; ``None`` takes the preset's value.
        denoiser_quality: OIDN's filter quality, ``"fast"`` (default: the same error as ``"high"``
            within 0.05 on the 8-bit scale, 2 % more on the glass edges, at half its time),
            ``"balanced"`` or ``"high"``.
    """

    quality: str = "default"
    spp: int | None = None
    sampler: str | None = None
    integrator: str = "transparent_shadows"
    max_depth: int = 12
    rr_depth: int = 3
    exposure: float | None = None
    auto_exposure_target: float = 0.20
    auto_exposure_range: tuple[float, float] = (0.25, 8.0)
    near_clip_m: float = 0.01
    firefly_ratio: float | None = 4.0
    firefly_floor: float = 0.05
    denoise: bool | None = None
    denoiser_quality: str = "fast"

    def __post_init__(self) -> None:
        from sim.render.denoise import QUALITIES

        if self.denoiser_quality not in QUALITIES:
            raise ValueError(f"denoiser_quality must be one of {QUALITIES}, got {self.denoiser_quality!r}")
        if self.denoise is not None and not isinstance(self.denoise, bool):
            raise ValueError(f"denoise must be True, False or None (the preset's), got {self.denoise!r}")
        if self.quality not in PRESETS:
            raise ValueError(f"quality must be one of {sorted(PRESETS)}, got {self.quality!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {self.integrator!r}")
        if self.spp is not None and self.spp < 1:
            raise ValueError(f"spp must be >= 1, got {self.spp}")
        if self.sampler is not None and self.sampler not in _SAMPLERS:
            raise ValueError(f"sampler must be one of {_SAMPLERS}, got {self.sampler!r}")
        if self.max_depth < 2 or not 1 <= self.rr_depth:
            raise ValueError(f"max_depth must be >= 2 and rr_depth >= 1, got {self.max_depth}, "
                             f"{self.rr_depth}")
        if self.exposure is not None and not self.exposure > 0:
            raise ValueError(f"exposure must be > 0 or None (automatic), got {self.exposure}")
        lo, hi = self.auto_exposure_range
        if not 0 < lo <= hi or not self.auto_exposure_target > 0:
            raise ValueError("auto_exposure_range must be 0 < min <= max and the target > 0")
        if self.firefly_ratio is not None and not self.firefly_ratio > 1:
            raise ValueError(f"firefly_ratio must be > 1 or None, got {self.firefly_ratio}")
        if not 0 < self.near_clip_m < 0.3:
            raise ValueError(f"near_clip_m must be in (0, 0.3) m, got {self.near_clip_m}")

    @property
    def samples_per_pixel(self) -> int:
        """The effective spp (stratified sampling rounds up to the next square)."""
        spp = self.spp if self.spp is not None else PRESETS[self.quality][0]
        if self.sampler_type == "stratified":
            side = int(round(spp ** 0.5))
            side = side if side * side >= spp else side + 1
            return side * side
        return spp

    @property
    def denoised(self) -> bool:
        """Whether the radiance is denoised (the field, or the preset's value)."""
        return self.denoise if self.denoise is not None else PRESETS[self.quality][2]

    @property
    def sampler_type(self) -> str:
        """The effective sampler name."""
        return self.sampler if self.sampler is not None else PRESETS[self.quality][1]
