"""Configuration of the simulated TransCG dataset generator and its presets."""

from __future__ import annotations

from dataclasses import dataclass, replace

from sim.capture import D435_IR_SIZE, CaptureConfig


@dataclass(frozen=True)
class GeneratorConfig:
    """What to generate.

    Attributes:
        scenes: number of scenes (numbered 1…scenes).
        perspectives: viewpoints per scene on the trajectory over the table.
        isolated_fraction: share of isolated scenes (the paper: half).
        test_fraction: share of test scenes, those containing a held-out object (the paper:
            23,524 of 57,715 samples ≈ 0.41).
        image_size: (width, height) of every written image; intrinsics scale with it.
        ir_size: (width, height) of the D435-like sensor's IR images (default its native 640×360,
            ``sim.capture.D435_IR_SIZE``).
        quality: renderer quality preset, ``"default"`` or ``"preview"``.
        radius_m: (min, max) camera distance from the scene centre along the trajectory.
        elevation_deg: (lowest, highest) camera elevation above the table along the trajectory.
        chunk: viewpoints per work item (a worker keeps one scene loaded for a chunk).
        seed: master seed; every scene and viewpoint derives its own seed from it.
    """

    scenes: int = 2
    perspectives: int = 4
    isolated_fraction: float = 0.5
    test_fraction: float = 0.4
    image_size: tuple[int, int] = (640, 360)
    ir_size: tuple[int, int] = D435_IR_SIZE
    quality: str = "default"
    radius_m: tuple[float, float] = (0.45, 0.75)
    elevation_deg: tuple[float, float] = (30.0, 70.0)
    chunk: int = 8
    seed: int = 0

    def __post_init__(self):
        if self.scenes < 1 or self.perspectives < 1 or self.chunk < 1:
            raise ValueError("GeneratorConfig: scenes, perspectives and chunk must be >= 1")
        for name in ("isolated_fraction", "test_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"GeneratorConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.quality not in ("default", "preview"):
            raise ValueError(f"GeneratorConfig.quality must be 'default' or 'preview', got {self.quality!r}")
        if not 0 < self.radius_m[0] <= self.radius_m[1]:
            raise ValueError(f"GeneratorConfig.radius_m must be 0 < min <= max, got {self.radius_m}")
        if not 5.0 <= self.elevation_deg[0] <= self.elevation_deg[1] <= 90.0:
            raise ValueError(f"GeneratorConfig.elevation_deg must be 5 <= lowest <= highest <= 90, "
                             f"got {self.elevation_deg}")

    def capture_config(self, sensor: str) -> CaptureConfig:
        """How the generator's camera ``sensor`` (``"d435"`` or ``"l515"``) captures a viewpoint:
        the images at ``image_size`` and ``quality``, the D435's IR at ``ir_size`` with the photon
        transport, and the references the failure labels need."""
        return CaptureConfig(sensor=sensor, quality=self.quality, image_size=tuple(self.image_size),
                             ir_size=tuple(self.ir_size), references=True)

    def to_dict(self) -> dict:
        """A JSON-ready copy (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "GeneratorConfig":
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


PRESETS = {
    # A few scenes and viewpoints at low resolution: a minute or two, for tests and quick checks.
    # The D435 model keeps its native 640×360 IR in every preset (docs/sensors.md: its precision
    # scales with the IR focal length, so a smaller preset must not shrink it).
    "tiny": GeneratorConfig(scenes=2, perspectives=2, image_size=(320, 180), quality="preview", chunk=2),
    # A few CPU hours: enough to train DFNet to a useful level.
    "small": GeneratorConfig(scenes=40, perspectives=24),
    # The grasp trials' camera (envs.backends.sim.SimBackendConfig.view: 75° elevation, 0.70 m)
    # from every side, mostly cluttered: what DFNet sees when it completes depth for the planner,
    # the table's edges and the floor beside them included, which the "small" views rarely show.
    "trials": GeneratorConfig(scenes=24, perspectives=6, isolated_fraction=0.25, test_fraction=0.25,
                              radius_m=(0.62, 0.78), elevation_deg=(62.0, 85.0)),
    # The paper's size: 130 scenes × 240 viewpoints, half isolated, half cluttered.
    "paper": GeneratorConfig(scenes=130, perspectives=240),
}


def preset(name: str, **overrides) -> GeneratorConfig:
    """A preset by name (``tiny``, ``small``, ``paper``) with optional field overrides."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
