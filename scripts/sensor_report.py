#!/usr/bin/env python3
"""The sensor fidelity report: how the simulated D435 and L515 fail, per material, distance and angle.

    python scripts/sensor_report.py --out runs/sensor_report
    python scripts/sensor_report.py --out runs/sensor_report --docs docs/sensor_report   # refresh the docs
    python scripts/sensor_report.py --out runs/sensor_seeds --seeds 20 --small-seeds 3  # acceptance over seeds

Renders probe tiles of every material family of the object library (and opaque references) above
the generator's table covers at 0.3–1.5 m and 0–70° incidence, with the D435 model (photon
transport, the generator's; and the preview quality's straight-line transport) and the L515 model.
Writes sensor_report.csv, sensor_report.md and PNG plots of the rates against distance and angle
under --out (and, with --docs, the markdown and the D435/L515 plots there). See docs/sensors.md.
The last line printed is a JSON object with the headline figures.

With --seeds N (and/or --small-seeds M) it measures the acceptance figures of generated datasets
instead (sim.generate.fidelity.sweep_seeds): N seeds of the tiny preset and M of the small settings
(2 scenes × 2 viewpoints each), from --first-seed on. It prints each seed's figures, then the median
and the worst seed of each, and which goals the worst seed misses; writes seed_sweep.json and
seed_sweep.md under --out; the last line printed is the summary as JSON.
"""

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from sim.sensors.report import ReportConfig, headline, run_report
from sim.sensors.report_files import write_report
from transcg.cli import cli_errors, image_size
from transcg.io import atomic_write_json, atomic_write_text

#: Where a seed sweep starts by default: seeds no test of the fast or slow suite generates.
FIRST_SEED = 1000


def _args(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--docs", default=None, help="also write the markdown and the D435/L515 plots here")
    d = ReportConfig()
    p.add_argument("--distances", type=float, nargs="+", default=list(d.distances_m), help="tile distances (m)")
    p.add_argument("--angles", type=float, nargs="+", default=list(d.angles_deg), help="incidence angles (deg)")
    p.add_argument("--size", type=image_size, default=d.size, help="colour image size WxH")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="instead of the probes: the acceptance figures over N seeds of the tiny preset")
    p.add_argument("--small-seeds", type=int, default=0, metavar="M",
                   help="… and over M seeds of the small settings (2 scenes x 2 viewpoints each)")
    p.add_argument("--first-seed", type=int, default=FIRST_SEED, help="first seed of a sweep")
    p.add_argument("--keep", default=None, help="keep the sweep's datasets in this folder (a rerun reuses them)")
    args = p.parse_args(argv)
    if args.seeds < 0 or args.small_seeds < 0 or args.first_seed < 0:
        p.error("--seeds, --small-seeds and --first-seed must be >= 0")
    return args


def _seed_line(record: dict) -> str:
    d, t = record["d435"], record["l515"]
    return (f"seed {record['seed']}: D435 opaque missing {d['opaque_missing']:.2%} (worst view "
            f"{d['worst_sample_missing']:.1%}), median rel. error {d['opaque_median_rel_err']:.2%}, clear failed "
            f"{d['clear_failed']:.1%}; L515 opaque missing {t['opaque_missing']:.2%}, clear failed "
            f"{t['clear_failed']:.1%}; {record['wall_s']:.0f} s")


def _summary_lines(sweep: dict) -> list[str]:
    from sim.generate.fidelity import goal_failures

    label = sweep["preset"] + (f" {sweep['overrides']}" if sweep["overrides"] else "")
    lines = [f"{label}, {len(sweep['per_seed'])} seeds: median / worst (seed)"]
    for cam, figures in sweep["summary"].items():
        for name, f in figures.items():
            lines.append(f"  {cam} {name}: {f['median']:.2%} / {f['worst']:.2%} (seed {f['worst_seed']}, "
                         f"{f['seeds']} seeds judged)")
    fails = goal_failures(sweep["summary"])
    lines.append("  goals at the worst seed: " + ("all hold" if not fails else "MISSED: " + "; ".join(fails)))
    return lines


def _sweep(args) -> None:
    from sim.generate.fidelity import SMALL_SWEEP, sweep_seeds

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [("tiny", args.seeds, {}), ("small", args.small_seeds, SMALL_SWEEP)]
    sweeps, lines = [], []
    for name, n, overrides in runs:
        if n == 0:
            continue
        bar = tqdm(total=n, desc=f"{name} seeds", unit="seed")

        def done(_i, _total, record, bar=bar):
            bar.write(_seed_line(record))
            bar.update(1)

        seeds = range(args.first_seed, args.first_seed + n)
        sweeps.append(sweep_seeds(seeds, name, workdir=args.keep, progress=done, **overrides))
        bar.close()
        lines += [_seed_line(r) for r in sweeps[-1]["per_seed"]] + _summary_lines(sweeps[-1]) + [""]
    paths = [atomic_write_json(out / "seed_sweep.json", sweeps),
             atomic_write_text(out / "seed_sweep.md", "```\n" + "\n".join(lines) + "```\n")]
    print("\n".join(lines))
    print("wrote " + ", ".join(str(x) for x in paths))
    print(json.dumps({s["preset"]: s["summary"] for s in sweeps}))


@cli_errors
def main(argv=None) -> None:
    args = _args(argv)
    if args.seeds or args.small_seeds:
        _sweep(args)
        return
    config = ReportConfig(tuple(args.distances), tuple(args.angles), tuple(args.size), args.seed)
    bar = tqdm(total=len(config.distances_m) * len(config.angles_deg), desc="probes", unit="scene")
    result = run_report(config, progress=lambda done, total: bar.update(1))
    bar.close()
    paths = write_report(result, args.out)
    if args.docs:
        paths += write_report(result, args.docs, plot_sensors=("d435", "l515"))
    print((paths[1].read_text()))
    print("wrote " + ", ".join(str(x) for x in paths))
    print(json.dumps(headline(result)))


if __name__ == "__main__":
    main()
