"""Failure rates of the simulated sensors measured on a generated dataset (docs/sensors.md).

:func:`dataset_rates` reads every sample of a dataset written by ``sim.generate`` and counts, per
camera (1 = D435, 2 = L515):

* on **opaque** pixels (outside the target mask) whose ground truth lies in ``[near_m, far_m]``:
  the fraction without depth and the median relative error ``|raw − gt| / gt`` of the others;
* on **clear-glass** pixels (targets of the library's ``clear`` family, found by re-rendering the
  instance map from the saved scene and trajectory): the fraction that is missing or more than
  ``max(1 cm, 1 %)`` off (the rule of :class:`sim.sensors.FailureCode`), judged only where a sensor
  that sees through the glass would be told apart from one that ranges it: where the surface behind
  the glass, straight on or refracted (:func:`sim.sensors.trace_references`), lies within that
  tolerance of the glass itself (a container's thin floor on the table, seen from above), seeing
  through *is* ranging the glass, and the pixel says nothing about the sensor. ``clear_failed_all``
  keeps the figure over every clear pixel (docs/sensors.md#clear-glass-judged-where-it-can-fail).

These are the figures of issue 17's acceptance: D435 opaque missing ≤ 5 %, median relative error
≤ 1 %; L515 opaque missing ≤ 2 %; clear glass ≥ 80 % missing or wrong.

:func:`sweep_seeds` measures them on one dataset per seed and :func:`summarize` gives each figure's
median and worst seed: issue 28 asks the goals (:data:`GOALS`) to hold at the worst of at least 20
seeds of the ``tiny`` preset and several of the ``small`` settings (``scripts/sensor_report.py
--seeds``, the slow suite).

It reads what the generator wrote (``sim.generate.worker``'s paths and poses), so it lives in
``sim.generate``, above ``sim.sensors`` (the generator imports the sensors, not the other way).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

CAMERA_NAMES = {1: "d435", 2: "l515"}


def _clear_instances(scene, lookup) -> list[int]:
    """Instance numbers of the scene's clear-glass objects."""
    out = []
    for o in scene.objects:
        material = o.material if o.material is not None else lookup(o.object_id).material
        if material.family == "clear":
            out.append(o.instance)
    return out


def sample_counts(raw_m: np.ndarray, gt_m: np.ndarray, mask: np.ndarray, clear: np.ndarray,
                  near_m: float = 0.4, far_m: float = 1.2, through_m: tuple = ()) -> dict:
    """Pixel counts of one sample (see the module docstring).

    Args:
        raw_m, gt_m: H×W float32 raw and ground-truth depth (m, 0 = none); mask: H×W bool target
            pixels; clear: H×W bool clear-glass pixels.
        through_m: H×W depths (m, 0 = none) a sensor that sees through the glass would measure
            (``References.behind_m``, ``refracted_m``); a clear pixel where one of them lies within
            the failure tolerance of ``gt_m`` is not judged. Empty: every clear pixel is judged.
    Returns:
        ``opaque`` (pixels), ``opaque_missing``, ``rel_err`` (1-D float array of the valid opaque
        pixels' relative errors), ``clear`` and ``clear_failed`` (the judged clear pixels and the
        failed ones), ``clear_all`` and ``clear_failed_all`` (the same over every clear pixel).
    """
    shapes = {raw_m.shape, gt_m.shape, mask.shape, clear.shape, *(t.shape for t in through_m)}
    if len(shapes) != 1:
        raise ValueError(f"raw, gt, mask, clear and through_m must share one shape, got {raw_m.shape}, "
                         f"{gt_m.shape}, {mask.shape}, {clear.shape}, {[t.shape for t in through_m]}")
    opaque = ~mask & (gt_m >= near_m) & (gt_m <= far_m)
    valid = opaque & (raw_m > 0)
    glass = clear & (gt_m > 0)
    wrong = ~_correct(raw_m, gt_m)
    judged = glass & ~np.logical_or.reduce([_correct(t, gt_m) for t in through_m], initial=False)
    return {"opaque": int(opaque.sum()), "opaque_missing": int((opaque & (raw_m == 0)).sum()),
            "rel_err": (np.abs(raw_m[valid] - gt_m[valid]) / gt_m[valid]).astype(np.float32),
            "clear": int(judged.sum()), "clear_failed": int((judged & wrong).sum()),
            "clear_all": int(glass.sum()), "clear_failed_all": int((glass & wrong).sum())}


def _correct(depth_m: np.ndarray, gt_m: np.ndarray) -> np.ndarray:
    """H×W bool: ``depth_m`` is present and within max(1 cm, 1 %) of ``gt_m`` (the failure labels' CORRECT)."""
    from sim.sensors import FailureCode, failure_labels

    return failure_labels(depth_m, gt_m) == FailureCode.CORRECT


def dataset_rates(root, near_m: float = 0.4, far_m: float = 1.2) -> dict:
    """Per-camera failure rates of a generated dataset (see the module docstring).

    Args:
        root: a dataset folder written by ``sim.generate.generate`` (scene.json and trajectory.npy
            kept per scene).
    Returns:
        ``{"d435": {...}, "l515": {...}}``, each with ``samples``, ``opaque_missing`` (fraction of
        all opaque pixels in range), ``worst_sample_missing``, ``opaque_median_rel_err``,
        ``clear_pixels`` and ``clear_failed`` (fraction of the judged clear pixels; NaN without any),
        ``clear_pixels_all`` and ``clear_failed_all`` (over every clear pixel).
    """
    from sim.generate.worker import camera_pose, scene_json_path, trajectory_path
    from sim.objects import get_object
    from sim.render import RenderConfig, Renderer
    from sim.scene import Scene
    from sim.sensors import trace_references
    from transcg.layout import read_sample
    from transcg.geometry import CAMERAS

    root = Path(root)
    scenes = sorted(int(p.name[5:]) for p in root.glob("scene*") if p.name[5:].isdigit())
    if not scenes:
        raise FileNotFoundError(f"{root}: no scene folders (scene1, scene2, …) of a generated dataset")
    renderer = Renderer(RenderConfig(quality="preview"))
    acc = {c: {"samples": 0, "rel": [], "worst": 0.0, **dict.fromkeys(COUNTED, 0)} for c in CAMERA_NAMES}
    for sid in scenes:
        scene = Scene.from_json(scene_json_path(root, sid))
        trajectory = np.load(trajectory_path(root, sid), allow_pickle=False)
        clear_ids = _clear_instances(scene, get_object)
        for pid in range(len(trajectory)):
            for camera in CAMERA_NAMES:
                if not (root / f"scene{sid}" / str(pid) / f"rgb{camera}.png").exists():
                    continue
                s = read_sample(root, sid, pid, camera, with_normals=False, with_poses=False)
                h, w = s.depth_m.shape
                pose, K = camera_pose(trajectory[pid], camera), CAMERAS[camera].scaled_K(w, h)
                gt = renderer.render_ground_truth(scene, pose, K, (w, h))
                clear = np.isin(gt.instance, clear_ids)
                through = ()
                if clear.any():
                    refs = trace_references(renderer.mitsuba_scene(scene, include_lights=False), pose, K, (w, h))
                    through = (refs.behind_m, refs.refracted_m)
                n = sample_counts(s.depth_m, s.depth_gt_m, s.mask, clear, near_m, far_m, through)
                a = acc[camera]
                a["samples"] += 1
                for k in COUNTED:
                    a[k] += n[k]
                a["rel"].append(n["rel_err"])
                a["worst"] = max(a["worst"], n["opaque_missing"] / max(n["opaque"], 1))
    return {CAMERA_NAMES[c]: _rates(a) for c, a in acc.items()}


def _rates(a: dict) -> dict:
    rel = np.concatenate(a["rel"]) if a["rel"] else np.zeros(0)
    return {"samples": a["samples"],
            "opaque_missing": a["opaque_missing"] / a["opaque"] if a["opaque"] else float("nan"),
            "worst_sample_missing": a["worst"],
            "opaque_median_rel_err": float(np.median(rel)) if len(rel) else float("nan"),
            "clear_pixels": a["clear"],
            "clear_failed": a["clear_failed"] / a["clear"] if a["clear"] else float("nan"),
            "clear_pixels_all": a["clear_all"],
            "clear_failed_all": a["clear_failed_all"] / a["clear_all"] if a["clear_all"] else float("nan")}


#: The pixel counts :func:`dataset_rates` adds up over a dataset's samples.
COUNTED = ("opaque", "opaque_missing", "clear", "clear_failed", "clear_all", "clear_failed_all")


# --- acceptance as a distribution over seeds (issue 28) -------------------------------------------

#: Issue 17's acceptance, held at the worst seed of a sweep (docs/sensors.md): the highest opaque
#: missing fraction per camera, and the lowest clear-glass failure fraction of either camera.
GOALS = {"d435_opaque_missing": 0.05, "l515_opaque_missing": 0.02, "clear_failed": 0.80}
#: A seed whose camera saw fewer clear-glass pixels than this is not judged on glass (a few
#: pixels at an object's rim give a rate without meaning).
MIN_CLEAR_PIXELS = 200
#: The scale of a sweep of the ``small`` settings (640×360, ``default`` quality): 2 scenes × 2
#: viewpoints per seed, as the slow suite's per-preset test, instead of the preset's 40 × 24.
SMALL_SWEEP = {"scenes": 2, "perspectives": 2}
#: Per-camera figures a sweep summarises, and whether a higher value is worse.
SWEEP_FIGURES = {"opaque_missing": True, "worst_sample_missing": True, "opaque_median_rel_err": True,
                 "clear_failed": False}


def sweep_seeds(seeds, preset_name: str = "tiny", workdir=None, progress=None, **overrides) -> dict:
    """Generate one dataset per seed and measure :func:`dataset_rates` on each.

    Args:
        seeds: master seeds (non-negative ints, no repeats).
        preset_name: a ``sim.generate.PRESETS`` name; ``overrides`` replace its fields (``scenes``,
            ``perspectives``, …; :data:`SMALL_SWEEP` for the ``small`` settings).
        workdir: keep each dataset in ``workdir/{preset}-seed{seed}`` (a rerun resumes or reuses
            it); ``None``: a temporary folder, deleted after each seed.
        progress: optional ``callback(done, total, record)`` after each seed.
    Returns:
        ``{"preset", "overrides", "per_seed": [{"seed", "wall_s", "d435": rates, "l515": rates}],
        "summary": summarize(per_seed)}`` (rates as :func:`dataset_rates`).
    """
    import contextlib
    import tempfile

    from sim.generate import generate, preset

    seeds = [int(s) for s in seeds]
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct non-negative integers, got {seeds}")
    config = preset(preset_name, **overrides)  # ValueError for an unknown preset or a bad field
    per_seed = []
    for seed in seeds:
        t0 = time.perf_counter()
        folder = (tempfile.TemporaryDirectory(prefix=f"sweep-{preset_name}-") if workdir is None
                  else contextlib.nullcontext(Path(workdir) / f"{preset_name}-seed{seed}"))
        with folder as root:
            generate(root, replace(config, seed=seed), workers=1, progress=False)
            rates = dataset_rates(root)
        per_seed.append({"seed": seed, "wall_s": time.perf_counter() - t0, **rates})
        if progress is not None:
            progress(len(per_seed), len(seeds), per_seed[-1])
    return {"preset": preset_name, "overrides": dict(overrides), "per_seed": per_seed,
            "summary": summarize(per_seed)}


def summarize(per_seed: list[dict]) -> dict:
    """Median and worst of each figure over seeds.

    Args:
        per_seed: records with ``seed`` and per camera (``d435``, ``l515``) the rates of
            :func:`dataset_rates`.
    Returns:
        ``{camera: {figure: {"median", "worst", "worst_seed", "seeds"}}}`` for the figures of
        :data:`SWEEP_FIGURES`; ``seeds`` counts the seeds judged (NaN rates, and glass rates on
        fewer than :data:`MIN_CLEAR_PIXELS` pixels, are left out; no seed left: NaN, worst_seed None).
    """
    if not per_seed:
        raise ValueError("summarize needs at least one seed's rates")
    out = {}
    for cam in CAMERA_NAMES.values():
        out[cam] = {}
        for figure, higher_is_worse in SWEEP_FIGURES.items():
            pairs = [(r["seed"], float(r[cam][figure])) for r in per_seed
                     if not np.isnan(r[cam][figure])
                     and (figure != "clear_failed" or r[cam]["clear_pixels"] >= MIN_CLEAR_PIXELS)]
            if not pairs:
                out[cam][figure] = {"median": float("nan"), "worst": float("nan"), "worst_seed": None, "seeds": 0}
                continue
            seed, worst = (max if higher_is_worse else min)(pairs, key=lambda p: p[1])
            out[cam][figure] = {"median": float(np.median([v for _, v in pairs])), "worst": worst,
                                "worst_seed": seed, "seeds": len(pairs)}
    return out


def goal_failures(summary: dict) -> list[str]:
    """The :data:`GOALS` a sweep's worst seed misses (empty: all hold), one line each."""
    fails = []
    for cam in CAMERA_NAMES.values():
        w = summary[cam]["opaque_missing"]
        limit = GOALS[f"{cam}_opaque_missing"]
        if not w["worst"] <= limit:  # NaN (no opaque pixel judged) fails too
            fails.append(f"{cam} opaque missing {w['worst']:.2%} at seed {w['worst_seed']} (goal <= {limit:.0%})")
        g = summary[cam]["clear_failed"]
        if g["seeds"] and g["worst"] < GOALS["clear_failed"]:
            fails.append(f"{cam} clear glass failed {g['worst']:.2%} at seed {g['worst_seed']} "
                         f"(goal >= {GOALS['clear_failed']:.0%})")
    return fails
