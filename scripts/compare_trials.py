#!/usr/bin/env python
"""Two grasp-trial runs of the same seeds, compared on the attempts that saw the same frame.

    python scripts/compare_trials.py runs/a.json runs/b.json [--depth-a dfnet] [--depth-b dfnet] \\
        [--oracle runs/gt.json]

Both files are ``grasp_trials.py --json`` outputs (``--validation`` runs included). Prints each
run's totals, then the first attempts of the experiments both ran: each run's successes there, the
pairs where only one succeeded, and the two-sided sign test of those (``envs.paired_trials``), with
a warning where the two captured their frames differently (``--depth dfnet`` renders only the RGB
its network reads, a plug-in every pixel: compare a candidate as ``--depth dfnet --dfnet-weights
W``). With ``--oracle``, a ``--depth gt`` run of the same seeds: the objects it never grasped, and
what each run spent on them and grasped of the rest. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json

from envs.paired_trials import (beyond_the_oracle, capture_differences, paired_first_attempts, run_config,
                                run_experiments, split_by_oracle)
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
    p.add_argument("--oracle", help="a --depth gt run of the same seeds: set apart the objects it never grasped")
    args = p.parse_args(argv)
    a, b = run_experiments(args.a, args.depth_a), run_experiments(args.b, args.depth_b)
    totals = {"a": _totals(a), "b": _totals(b)}
    for name, path in (("a", args.a), ("b", args.b)):
        t = totals[name]
        print(f"{name}: {path}: {t['grasped']} / {t['objects']} objects grasped in {t['attempts']} attempts")
    paired = paired_first_attempts(a, b)
    configs = run_config(args.a), run_config(args.b)
    if all(configs):
        paired["capture_differences"] = capture_differences(*configs)
        for line in paired["capture_differences"]:
            print(f"warning: the first frames differ, not only the depth: {line}")
    else:  # unknown, not "none": the JSON says null
        paired["capture_differences"] = None
        print("note: a run records no trials config, so whether both captured the same frames cannot be checked")
    print(f"first attempts of the {paired['pairs']} experiments both ran: a {paired['successes_a']} successes, "
          f"b {paired['successes_b']}; only a {paired['only_a']}, only b {paired['only_b']} "
          f"(sign test p = {paired['p_value']:.3f})")
    report = {"totals": totals, "first_attempts": paired}
    if args.oracle:
        beyond = beyond_the_oracle(run_experiments(args.oracle, "gt"))
        print(f"never grasped by the oracle ({args.oracle}): {', '.join(sorted(beyond)) or 'none'}")
        report["oracle"] = {"beyond": sorted(beyond)}
        for name, runs in (("a", a), ("b", b)):
            split = report["oracle"][name] = split_by_oracle(runs, beyond)
            far, rest = split["beyond"], split["rest"]
            print(f"{name}: {far['attempts']} attempts on those {far['objects']} objects ({far['grasped']} grasped); "
                  f"the other {rest['objects']}: {rest['grasped']} grasped in {rest['attempts']} attempts")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
