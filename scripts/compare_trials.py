#!/usr/bin/env python
"""Two grasp-trial runs of the same seeds, compared on the attempts that saw the same frame.

    python scripts/compare_trials.py runs/a.json runs/b.json [--depth-a dfnet] [--depth-b dfnet]

Both files are ``grasp_trials.py --json`` outputs (``--validation`` runs included). Prints each
run's totals, then the first attempts of the experiments both ran: each run's successes there, the
pairs where only one succeeded, and the two-sided sign test of those (``envs.paired_trials``). The
last line is JSON.
"""

from __future__ import annotations

import argparse
import json

from envs.paired_trials import paired_first_attempts, run_experiments
from transcg.cli import cli_errors


def _totals(experiments: list[dict]) -> dict:
    grasped = sum(e["num_grasped"] for e in experiments)
    return {"objects": sum(e["num_objects"] for e in experiments), "grasped": grasped,
            "attempts": sum(e["num_attempts"] for e in experiments)}


@cli_errors
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--depth-a", help="depth source of A (default: its only one)")
    p.add_argument("--depth-b", help="depth source of B (default: its only one)")
    args = p.parse_args(argv)
    a, b = run_experiments(args.a, args.depth_a), run_experiments(args.b, args.depth_b)
    totals = {"a": _totals(a), "b": _totals(b)}
    for name, path in (("a", args.a), ("b", args.b)):
        t = totals[name]
        print(f"{name}: {path}: {t['grasped']} / {t['objects']} objects grasped in {t['attempts']} attempts")
    paired = paired_first_attempts(a, b)
    print(f"first attempts of the {paired['pairs']} experiments both ran: a {paired['successes_a']} successes, "
          f"b {paired['successes_b']}; only a {paired['only_a']}, only b {paired['only_b']} "
          f"(sign test p = {paired['p_value']:.3f})")
    print(json.dumps({"totals": totals, "first_attempts": paired}))


if __name__ == "__main__":
    main()
