#!/usr/bin/env python
"""Seconds per D435 capture on a fixed cluttered trials scene, by stage, with Dr.Jit's kernel misses.

    python scripts/bench_capture.py [--captures 5] [--scene-seed 3] [--baseline /path/to/old/tree]

Builds the cluttered test-split scene of ``--scene-seed`` (``sim.scene.generate.make_scene``) and the
trials' D435 (``sim.capture.make_sensor``: photon transport, 640×360 IR, no references), seen from
the trials' fixed view (``SimBackendConfig.view``). One warm-up capture (JIT compilation), then
``--captures`` captures with seeds 1..N from the same pose, as a grasp trial takes them. Per capture:
wall and process-CPU seconds, the sensor's stages (``ir_render`` = photon pass + camera pass, of which
``intersect`` is the time inside ``sim.sensors.tracing.intersect``; ``matching`` = noise + SGBM;
``other`` = the rest: re-projection, argument checks) and ``kernel_misses``, the JIT kernels Dr.Jit had
to compile because its in-memory cache did not hold them (``dr.kernel_history``).

``--baseline TREE`` runs the same measurement with ``PYTHONPATH=TREE`` in subprocesses (e.g. a
``git worktree`` of the old commit), alternating old and new rounds so that both see the same load
of a shared machine, and prints the ratio of the medians. Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from transcg.cli import cli_errors, positive_int

VIEW = (0.0, 75.0, 0.70)  # envs.backends.sim.SimBackendConfig.view: the trials' camera


def _cpu_model() -> str:
    """The CPU's model name, its widest vector ISA and the core count (from /proc/cpuinfo)."""
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return "unknown CPU"
    names = [ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")]
    isa = "AVX-512" if "avx512f" in text else "AVX2" if "avx2" in text else "no AVX2"
    return f"{names[0] if names else 'unknown CPU'}, {isa}, {os.cpu_count()} cores"


class _Timer:
    """Wraps a module function and sums the seconds spent inside it."""

    def __init__(self, module, name: str):
        self.module, self.name, self.inner, self.seconds = module, name, getattr(module, name), 0.0
        setattr(module, name, self)

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.inner(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0


def measure(captures: int, scene_seed: int, fresh_scene: bool = False) -> dict:
    """Per-capture figures (lists, one entry per timed capture) in this process; ``fresh_scene``
    loads the Mitsuba scene anew (same content, a new ``mi.Scene``) before every capture."""
    import drjit as dr

    from sim.capture import CaptureConfig, make_sensor
    from sim.objects import get_object
    from sim.render import RenderConfig, Renderer
    from sim.scene import fixed_view
    from sim.scene.generate import make_scene
    from sim.sensors import tracing

    scene = make_scene(scene_seed, "cluttered", "test")

    def load():
        return Renderer(RenderConfig(quality="preview"), objects=get_object).mitsuba_scene(scene, include_lights=False)

    mi_scene = load()
    config = CaptureConfig()
    sensor, T_world_cam = make_sensor(config), fixed_view(*VIEW)
    timer = _Timer(tracing, "intersect")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    sensor.capture(mi_scene, T_world_cam, config.K, config.size, seed=0)  # warm-up: JIT compilation
    dr.kernel_history_clear()
    rows = []
    for seed in range(1, captures + 1):
        if fresh_scene:
            mi_scene = load()
            dr.kernel_history_clear()
        timer.seconds = 0.0
        w0, c0 = time.perf_counter(), time.process_time()
        out = sensor.capture(mi_scene, T_world_cam, config.K, config.size, seed=seed)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
        st = out.timings_s
        render = st.get("photon_pass", 0.0) + st.get("camera_pass", 0.0)
        rows.append({"s": wall, "cpu_s": cpu, "ir_render_s": render, "intersect_s": timer.seconds,
                     "matching_s": st.get("matching", 0.0), "other_s": wall - render - st.get("matching", 0.0),
                     "kernel_misses": sum(1 for k in jit if not k["cache_hit"]),
                     "compile_ms": sum(k.get("backend_time", 0.0) for k in jit if not k["cache_hit"]),
                     "kernels": len(jit)})
    return {"code": os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(tracing.__file__)))),
            "objects": len(scene.objects), "captures": rows}


def _medians(rows: list[dict]) -> dict:
    return {k: round(statistics.median(r[k] for r in rows), 4) for k in rows[0]}


def _subprocess(tree: str | None, captures: int, scene_seed: int, fresh_scene: bool) -> dict:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.path.abspath(tree) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, os.path.abspath(__file__), "--captures", str(captures), "--scene-seed", str(scene_seed),
           "--raw"] + (["--fresh-scene"] if fresh_scene else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def run(args) -> dict:
    if args.baseline is None:
        res = measure(args.captures, args.scene_seed, args.fresh_scene)
        return {"scene_seed": args.scene_seed, "fresh_scene": args.fresh_scene, "objects": res["objects"], "new": _medians(res["captures"]),
                "new_code": res["code"]}
    runs = {"old": [], "new": []}
    code, objects = {}, None
    for _ in range(args.rounds):
        for name, tree in (("old", args.baseline), ("new", None)):
            res = _subprocess(tree, args.captures, args.scene_seed, args.fresh_scene)
            runs[name] += res["captures"]
            code[name], objects = res["code"], res["objects"]
    old, new = _medians(runs["old"]), _medians(runs["new"])
    return {"scene_seed": args.scene_seed, "fresh_scene": args.fresh_scene, "objects": objects, "rounds": args.rounds, "old": old, "new": new,
            "old_code": code["old"], "new_code": code["new"], "ratio_s": round(new["s"] / old["s"], 3),
            "ratio_cpu_s": round(new["cpu_s"] / old["cpu_s"], 3)}


@cli_errors
def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--captures", type=positive_int, default=5, help="timed captures per round (after 1 warm-up)")
    p.add_argument("--scene-seed", type=int, default=3)
    p.add_argument("--baseline", default=None, help="a source tree of the old code (PYTHONPATH) to compare with")
    p.add_argument("--rounds", type=positive_int, default=2, help="alternating old/new rounds with --baseline")
    p.add_argument("--fresh-scene", action="store_true",
                   help="load the scene anew before every capture (as the trials do after each attempt)")
    p.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)  # one process's rows, for --baseline
    args = p.parse_args(argv)
    if args.baseline is not None and not os.path.isfile(os.path.join(args.baseline, "sim", "sensors", "stereo.py")):
        raise ValueError(f"--baseline must be a source tree of this project (with sim/sensors/stereo.py), "
                         f"got {args.baseline!r}")
    if args.raw:
        res = measure(args.captures, args.scene_seed, args.fresh_scene)
        print(json.dumps(res))
        return res
    result = {"cpu": _cpu_model(), "load_avg_1min": round(os.getloadavg()[0], 1), **run(args)}
    cols = ["s", "cpu_s", "ir_render_s", "intersect_s", "matching_s", "other_s", "kernel_misses", "compile_ms"]
    print(f"D435 capture, 640x360 IR, scene seed {args.scene_seed} ({result['objects']} objects"
          f"{', loaded anew per capture' if args.fresh_scene else ''}), medians per capture; load {result['load_avg_1min']} ({result['cpu']})")
    print(f"{'code':<6}" + "".join(f"{c:>14}" for c in cols))
    for name in ("old", "new"):
        if name in result:
            print(f"{name:<6}" + "".join(f"{result[name][c]:>14.3f}" for c in cols))
    if "ratio_s" in result:
        print(f"new / old: {result['ratio_s']:.3f} wall, {result['ratio_cpu_s']:.3f} CPU")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
