"""Benchmark the depth sensors: seconds per capture by stage, and error figures on glass vs opaque.

    .venv/bin/python scripts/bench_sensors.py [--repeats 3] [--sizes 640x360 320x180] [--sensors d435 d435_straight l515]

Sensors by the simulator's names (``sim.capture.SENSORS``): ``d435`` (the generator's photon
transport), ``d435_straight`` (the cheap straight-line transport) and ``l515``. Every capture uses
the colour camera size given; the D435's IR images default to 640×360 (``--ir-size`` changes it).
``s_per_capture`` is wall time, ``cpu_s_per_capture`` the process CPU time (all threads; less
sensitive to a shared machine). Prints a table and, as the last line, one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from transcg.cli import cli_errors, image_size


SENSORS = ("d435", "d435_straight", "l515")


def _sensor(name: str, ir_size, spp: int):
    from sim.sensors import ActiveStereoSensor, StereoConfig, TimeOfFlightSensor, ToFConfig
    if name == "l515":
        return TimeOfFlightSensor(ToFConfig())
    transport = "straight" if name == "d435_straight" else "photon"
    return ActiveStereoSensor(StereoConfig(transport=transport, ir_size=ir_size, spp=spp))


def run(sensors, sizes, repeats: int, ir_size, spp: int) -> dict:
    """Median seconds per stage and error figures for each (sensor, size); see the module docstring."""
    from sim.sensors import demo_scenes, error_summary
    from transcg.geometry import D435, L515

    scene = demo_scenes.bench_scene()
    results = {}
    for name in sensors:
        sensor = _sensor(name, ir_size, spp)
        cam = L515 if name == "l515" else D435
        for size in sizes:
            K = cam.scaled_K(*size)
            sensor.capture(scene, demo_scenes.T_WORLD_CAM, K, size, seed=0)  # warm-up: JIT compilation
            stages, totals, cpu, out = {}, [], [], None
            for rep in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                out = sensor.capture(scene, demo_scenes.T_WORLD_CAM, K, size, seed=rep + 1)
                totals.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                for k, v in out.timings_s.items():
                    stages.setdefault(k, []).append(v)
            key = f"{name}@{size[0]}x{size[1]}"
            results[key] = {"s_per_capture": statistics.median(totals), "cpu_s_per_capture": statistics.median(cpu),
                            **{f"{k}_s" if k != "photons" else k: statistics.median(v) for k, v in stages.items()},
                            **error_summary(out.depth_m, out.references)}
    return results


@cli_errors
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", nargs="+", type=image_size, default=[(640, 360), (320, 180)])
    parser.add_argument("--sensors", nargs="+", default=list(SENSORS), choices=SENSORS)
    parser.add_argument("--ir-size", type=image_size, default=(640, 360))
    parser.add_argument("--spp", type=int, default=4)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.spp < 1:  # before minutes of rendering, not after (no median of nothing)
        raise ValueError(f"--repeats and --spp must be >= 1, got {args.repeats} and {args.spp}")
    res = run(args.sensors, args.sizes, args.repeats, args.ir_size, args.spp)
    cols = ["s_per_capture", "cpu_s_per_capture", "photon_pass_s", "camera_pass_s", "matching_s", "reprojection_s", "tracing_s",
            "references_s", "opaque_missing", "opaque_rel_err", "glass_missing", "glass_wrong", "glass_correct"]
    print(f"{'capture':28s}" + "".join(f"{c[:14]:>15s}" for c in cols))
    for key, r in res.items():
        print(f"{key:28s}" + "".join(f"{r[c]:15.4f}" if c in r else f"{'-':>15s}" for c in cols))
    print(json.dumps({k: {kk: (round(vv, 5) if isinstance(vv, float) else vv) for kk, vv in v.items()}
                      for k, v in res.items()}))


if __name__ == "__main__":
    main()
