"""Issue 17's acceptance on generated datasets: opaque surfaces hold at every preset and seed, glass fails.

On opaque pixels at 0.4–1.2 m: D435 missing ≤ 5 % and median relative error ≤ 1 %, L515 missing
≤ 2 %; clear glass ≥ 80 % missing or wrong (sim.generate.fidelity, docs/sensors.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.generate import PRESETS, generate, preset
from sim.generate.fidelity import (MIN_CLEAR_PIXELS, SMALL_SWEEP, dataset_rates, goal_failures, sample_counts,
                                   summarize, sweep_seeds)

#: The slow sweeps' seeds (issue 28): the goals must hold at the worst of >= 20 seeds of the tiny
#: preset and of several of the small settings, none of them a seed the other tests use.
SWEEP_TINY_SEEDS = range(1000, 1020)
SWEEP_SMALL_SEEDS = range(1000, 1003)


def _rates(missing: float, clear_failed: float, clear_pixels: int = 1000) -> dict:
    return {"samples": 4, "opaque_missing": missing, "worst_sample_missing": 2 * missing,
            "opaque_median_rel_err": 0.002, "clear_pixels": clear_pixels, "clear_failed": clear_failed}


def test_summarize_takes_median_and_worst_seed():
    per_seed = [{"seed": s, "d435": _rates(m, g), "l515": _rates(m / 10, g, p)}
                for s, m, g, p in [(7, 0.01, 0.9, 5000), (8, 0.04, 0.85, 10), (9, 0.02, 0.95, 5000)]]
    sm = summarize(per_seed)
    assert sm["d435"]["opaque_missing"] == {"median": 0.02, "worst": 0.04, "worst_seed": 8, "seeds": 3}
    assert sm["d435"]["clear_failed"]["worst"] == 0.85 and sm["d435"]["clear_failed"]["worst_seed"] == 8
    # seed 8's L515 saw 10 clear pixels (< MIN_CLEAR_PIXELS): not judged on glass
    assert 10 < MIN_CLEAR_PIXELS and sm["l515"]["clear_failed"]["seeds"] == 2
    assert sm["l515"]["clear_failed"]["worst"] == 0.9 and sm["l515"]["clear_failed"]["worst_seed"] == 7
    assert goal_failures(sm) == []
    per_seed[1]["d435"]["opaque_missing"] = 0.081  # issue 28's seed 2718 figure
    per_seed[2]["l515"]["clear_failed"] = 0.5
    fails = goal_failures(summarize(per_seed))
    assert len(fails) == 2 and "d435 opaque missing 8.10% at seed 8" in fails[0] and "l515 clear glass" in fails[1]


def test_summarize_without_glass_in_view_and_bad_seeds():
    sm = summarize([{"seed": 1, "d435": _rates(0.01, float("nan"), 0), "l515": _rates(0.0, float("nan"), 0)}])
    assert sm["d435"]["clear_failed"]["seeds"] == 0 and sm["d435"]["clear_failed"]["worst_seed"] is None
    assert goal_failures(sm) == []  # no glass judged: only the opaque goals apply
    with pytest.raises(ValueError, match="at least one"):
        summarize([])
    for seeds in ([], [3, 3], [-1]):
        with pytest.raises(ValueError, match="distinct non-negative"):
            sweep_seeds(seeds)
    with pytest.raises(ValueError, match="unknown preset"):
        sweep_seeds([1], "huge")


def _check(rates: dict, label: str) -> None:
    d, t = rates["d435"], rates["l515"]
    assert d["samples"] > 0 and t["samples"] > 0, label
    assert d["opaque_missing"] <= 0.05, (label, d)
    assert d["opaque_median_rel_err"] <= 0.01, (label, d)
    assert t["opaque_missing"] <= 0.02, (label, t)
    for cam in (d, t):
        if cam["clear_pixels"] >= 200:  # enough clear glass in view to judge
            assert cam["clear_failed"] >= 0.8, (label, cam)


def test_sample_counts_known_answer():
    gt = np.array([[0.5, 1.0, 1.0, 2.0, 0.8, 0.8]], np.float32)
    raw = np.array([[0.505, 0.0, 1.02, 2.0, 0.0, 0.9]], np.float32)
    mask = np.array([[0, 0, 0, 0, 1, 1]], bool)
    n = sample_counts(raw, gt, mask, clear=mask)
    assert n["opaque"] == 3 and n["opaque_missing"] == 1  # 2.0 m is out of range
    assert np.allclose(np.sort(n["rel_err"]), [0.01, 0.02])
    assert n["clear"] == 2 and n["clear_failed"] == 2  # missing, and 10 cm off
    assert n["clear_all"] == 2 and n["clear_failed_all"] == 2
    with pytest.raises(ValueError, match="one shape"):
        sample_counts(raw, gt[:, :3], mask, mask)


def test_clear_glass_is_judged_only_where_seeing_through_is_wrong():
    """A glass floor 5 mm above the table: a sensor that sees through ranges it "right" by geometry,
    so that pixel is not judged; where the table lies 10 cm behind, it is."""
    gt = np.array([[0.800, 0.800, 0.800]], np.float32)
    behind = np.array([[0.805, 0.900, 0.0]], np.float32)  # the table 5 mm / 10 cm behind; nothing
    refracted = np.array([[0.0, 0.95, 0.0]], np.float32)
    raw = np.array([[0.805, 0.900, 0.0]], np.float32)  # the sensor saw through everywhere, or nothing
    clear = np.ones((1, 3), bool)
    n = sample_counts(raw, gt, clear, clear, through_m=(behind, refracted))
    assert n["clear_all"] == 3 and n["clear_failed_all"] == 2  # the floor pixel reads "right"
    assert n["clear"] == 2 and n["clear_failed"] == 2          # judged where it can fail: both failed
    refracted_close = np.array([[0.0, 0.805, 0.0]], np.float32)  # the refracted path lands on the glass too
    assert sample_counts(raw, gt, clear, clear, through_m=(behind, refracted_close))["clear"] == 1
    with pytest.raises(ValueError, match="one shape"):
        sample_counts(raw, gt, clear, clear, through_m=(behind[:, :2],))


def test_dataset_rates_needs_a_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="no scene folders"):
        dataset_rates(tmp_path)


def test_opaque_surfaces_hold_on_a_tiny_scene(tmp_path):
    """The fast variant: one cluttered scene of the tiny preset at seed 0 (2 viewpoints × 2 cameras).

    Rates are pooled over the dataset: its first view, where glass fills most of the image, misses
    a fifth of its few opaque pixels, nearly all beside the glass (docs/sensors.md).
    """
    generate(tmp_path, preset("tiny", seed=0, scenes=1), workers=1, progress=False)
    _check(dataset_rates(tmp_path), "tiny seed 0, scene 1")


def _sensor_variants() -> dict:
    """One generator config per distinct sensor-relevant setting among the presets."""
    out = {}
    for name, cfg in PRESETS.items():
        out.setdefault((cfg.image_size, cfg.ir_size, cfg.quality), name)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 11, 3, 7])
def test_opaque_surfaces_hold_at_tiny_on_several_seeds(tmp_path, seed):
    generate(tmp_path, preset("tiny", seed=seed), workers=1, progress=False)
    _check(dataset_rates(tmp_path), f"tiny seed {seed}")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(_sensor_variants().values()) - {"tiny"}))
def test_opaque_surfaces_hold_at_every_preset(tmp_path, name):
    generate(tmp_path, preset(name, seed=5, scenes=2, perspectives=2), workers=1, progress=False)
    _check(dataset_rates(tmp_path), f"{name} seed 5")


def _sweep_report(sweep: dict) -> str:
    return "\n".join(f"seed {r['seed']}: d435 {r['d435']['opaque_missing']:.2%} l515 {r['l515']['opaque_missing']:.2%} "
                     f"glass {r['d435']['clear_failed']:.1%}/{r['l515']['clear_failed']:.1%}" for r in sweep["per_seed"])


@pytest.mark.slow
def test_goals_hold_at_the_worst_of_20_tiny_seeds():
    """Issue 28: D435 opaque missing <= 5 %, L515 <= 2 %, clear glass >= 80 % failed at the WORST
    seed (docs/sensors.md; about 20 CPU minutes)."""
    sweep = sweep_seeds(SWEEP_TINY_SEEDS, "tiny")
    assert len(sweep["per_seed"]) >= 20
    assert goal_failures(sweep["summary"]) == [], _sweep_report(sweep)
    assert sweep["summary"]["d435"]["opaque_median_rel_err"]["worst"] <= 0.01, _sweep_report(sweep)


@pytest.mark.slow
def test_goals_hold_at_the_worst_small_seed():
    """The same at the small settings (640×360, default quality; SMALL_SWEEP's 2 × 2 views per seed)."""
    sweep = sweep_seeds(SWEEP_SMALL_SEEDS, "small", **SMALL_SWEEP)
    assert goal_failures(sweep["summary"]) == [], _sweep_report(sweep)
