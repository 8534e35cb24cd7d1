"""Render timings for ``scripts/bench_render.py``: seconds per viewpoint in one Mitsuba variant.

The Mitsuba variant is fixed per process, so the script runs :func:`bench_variant` in one
subprocess per variant (``TRANSCG_MI_VARIANT`` set) and collects the records.
"""

from __future__ import annotations

import time

import numpy as np

from sim.mitsuba_setup import current_variant, ensure_variant
from sim.render import RenderConfig, Renderer, linear_to_srgb8
from sim.scene import make_scene, viewpoint_trajectory
from transcg.geometry import D435


def _median_time(fn, repeats: int) -> float:
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_variant(sizes=((640, 360), (320, 240)), scene_types=("isolated", "cluttered"),
                  qualities=("default", "preview"), repeats: int = 2, seed: int = 0,
                  raw_spp=()) -> list[dict]:
    """Median seconds per viewpoint of RGB (each quality) and ground truth in this process's variant.

    Each repeat renders another viewpoint of the scene's trajectory (a new sensor, as in
    dataset generation); one untimed render per renderer and size warms up the JIT first.
    ``raw_spp`` adds undenoised renders at those spp (e.g. 12, the default before denoising), to
    compare with in the same run.

    Returns:
        records ``{variant, scene, size, stage, seconds, spp}``; stage is ``rgb_<quality>``,
        ``rgb_raw<spp>`` or ``ground_truth``.
    """
    ensure_variant()
    variant = current_variant()
    records = []
    for scene_type in scene_types:
        scene = make_scene(seed, scene_type, "train")
        views = scene.viewpoints()
        pick = [views[(37 * i + 20) % len(views)] for i in range(repeats)]
        renderers = {f"rgb_{q}": Renderer(RenderConfig(quality=q)) for q in qualities}
        renderers.update({f"rgb_raw{s}": Renderer(RenderConfig(spp=s, denoise=False)) for s in raw_spp})
        warm = Renderer(RenderConfig(quality="preview", spp=1))
        for w, h in sizes:
            K = D435.scaled_K(w, h)
            warm.render_ground_truth(scene, pick[0], K, (w, h))
            for r in renderers.values():
                r.render_rgb(scene, pick[0], K, (w, h), seed=99)
            times = {q: [] for q in renderers}
            for i in range(repeats):  # round-robin: load drifting on a shared machine hits all alike
                for q, r in renderers.items():
                    times[q].append(_median_time(lambda _: r.render_rgb(scene, pick[i], K, (w, h), seed=i), 1))
            for q, r in renderers.items():
                records.append(dict(variant=variant, scene=scene_type, size=f"{w}x{h}", stage=q,
                                    seconds=float(np.median(times[q])), spp=r.config.samples_per_pixel))
            secs = _median_time(lambda i: warm.render_ground_truth(scene, pick[i], K, (w, h)), repeats)
            records.append(dict(variant=variant, scene=scene_type, size=f"{w}x{h}", stage="ground_truth",
                                seconds=secs, spp=1))
    return records


def format_table(records: list[dict]) -> str:
    """A readable table: one row per (variant, scene, size), one column per stage."""
    stages = sorted({r["stage"] for r in records}, key=lambda s: (s == "ground_truth", s))
    rows = {}
    for r in records:
        rows.setdefault((r["variant"], r["scene"], r["size"]), {})[r["stage"]] = r["seconds"]
    head = f"{'variant':<13} {'scene':<10} {'size':<8} " + " ".join(f"{s + ' [s]':>18}" for s in stages)
    lines = [head, "-" * len(head)]
    for (variant, scene, size), vals in rows.items():
        cells = " ".join(f"{vals.get(s, float('nan')):>18.3f}" for s in stages)
        lines.append(f"{variant:<13} {scene:<10} {size:<8} {cells}")
    return "\n".join(lines)


def _reference(scene, T, K, size, integrator: str, spp: int, chunk_spp: int = 64) -> np.ndarray:
    """A high-spp linear image, the mean of ``spp / chunk_spp`` renders (bounded wavefront memory)."""
    chunks = max(1, -(-spp // chunk_spp))
    r = Renderer(RenderConfig(spp=-(-spp // chunks), sampler="independent", integrator=integrator, exposure=1.0,
                              denoise=False))
    return np.mean([r.render_linear(scene, T, K, size, seed=10_000 + i) for i in range(chunks)], axis=0)


def _edge_band(mask: np.ndarray, px: int = 2) -> np.ndarray:
    """Pixels within ``px`` of the mask's boundary (both sides): the glass silhouettes."""
    import cv2

    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    m = mask.astype(np.uint8)
    return (cv2.dilate(m, kernel) - cv2.erode(m, kernel)).astype(bool)


def _rmse8(img8: np.ndarray, ref8: np.ndarray, where: np.ndarray) -> float:
    return float(np.sqrt(np.mean((img8[where] - ref8[where]) ** 2))) if where.any() else float("nan")


def noise_study(configs=(("transparent_shadows", 2), ("transparent_shadows", 4), ("transparent_shadows", 12)),
                size=(320, 180), reference_spp: int = 512, denoisers=("high",), scene_seed: int = 3,
                scene_type: str = "cluttered", repeats: int = 2) -> list[dict]:
    """Image error and time per (integrator, spp), raw and denoised, against a high-spp reference.

    One view of one generated scene; every image is exposed with the gain of the first
    integrator's reference and compared in 8-bit sRGB, so the figures are comparable across rows.
    The error is measured on the whole image, on the transparent-object mask (targets of the
    ground truth) and on its 2-px edge band (glass silhouettes). Each spp is rendered once without
    the denoiser's features (the raw row's time) and once with them (each denoised row's time is
    that render plus the denoiser), so the two times are both what a capture would pay.

    Returns:
        records ``{integrator, spp, denoiser, rmse8, rmse8_mask, rmse8_edge, seconds, render_s,
        denoise_s}``: errors are means over ``repeats`` seeds, times medians; ``denoiser`` is
        ``None`` for the raw image, else the OIDN quality.
    """
    from sim.render.denoise import denoise

    scene = make_scene(scene_seed, scene_type, "train")
    T = viewpoint_trajectory(4, radius_m=(0.45, 0.75), rings=4, seed=1)[1]
    K = D435.scaled_K(*size)
    mask = Renderer(RenderConfig(denoise=False)).render_ground_truth(scene, T, K, size).mask
    areas = {"rmse8": np.ones_like(mask), "rmse8_mask": mask, "rmse8_edge": _edge_band(mask)}
    references, gain = {}, None
    for integrator in dict.fromkeys(name for name, _ in configs):
        references[integrator] = _reference(scene, T, K, size, integrator, reference_spp)
        gain = Renderer(RenderConfig(denoise=False)).exposure_gain(references[integrator]) if gain is None else gain

    def to8(linear):
        return linear_to_srgb8(linear * gain).astype(np.float32)

    renderers = {(name, spp): Renderer(RenderConfig(spp=spp, sampler="independent", integrator=name,
                                                    exposure=1.0, denoise=False)) for name, spp in configs}
    for r in renderers.values():  # JIT warm-up, both kernels
        r.render_features(scene, T, K, size, seed=0, features=False)
        if denoisers:
            denoise(*r.render_features(scene, T, K, size, seed=0), quality=denoisers[0])
    rows = {(c, q): dict(err=[], render=[], denoise=[]) for c in renderers for q in (None, *denoisers)}
    # Round-robin over the configurations, so load that drifts on a shared machine hits all alike.
    for i in range(repeats):
        for c, r in renderers.items():
            ref8 = to8(references[c[0]])
            t = time.perf_counter()
            raw, _, _ = r.render_features(scene, T, K, size, seed=i + 1, features=False)
            rows[c, None]["render"].append(time.perf_counter() - t)
            rows[c, None]["denoise"].append(0.0)
            rows[c, None]["err"].append([_rmse8(to8(raw), ref8, a) for a in areas.values()])
            if not denoisers:
                continue
            t = time.perf_counter()
            color, albedo, normal = r.render_features(scene, T, K, size, seed=i + 1)
            t_render = time.perf_counter() - t
            for q in denoisers:
                t = time.perf_counter()
                clean = denoise(color, albedo, normal, q)
                rows[c, q]["denoise"].append(time.perf_counter() - t)
                rows[c, q]["render"].append(t_render)
                rows[c, q]["err"].append([_rmse8(to8(clean), ref8, a) for a in areas.values()])
    records = []
    for ((integrator, spp), q), row in rows.items():
        err = np.mean(row["err"], axis=0)
        render_s, denoise_s = float(np.median(row["render"])), float(np.median(row["denoise"]))
        records.append(dict(integrator=integrator, spp=spp, denoiser=q, **dict(zip(areas, map(float, err))),
                            seconds=render_s + denoise_s, render_s=render_s, denoise_s=denoise_s))
    return records
