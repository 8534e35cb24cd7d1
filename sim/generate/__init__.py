"""The simulated TransCG dataset generator (``scripts/generate_dataset.py``)."""

from sim.generate.presets import PRESETS, GeneratorConfig, preset
from sim.generate.runner import ManifestMismatchError, generate, index_complete_scenes

__all__ = ["PRESETS", "GeneratorConfig", "ManifestMismatchError", "generate", "index_complete_scenes", "preset"]
