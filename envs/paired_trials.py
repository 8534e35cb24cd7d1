"""Two grasp-trial runs on the same scenes, compared attempt for attempt where they can be.

An experiment's seed fixes its scene, so two runs of the same seeds (two networks, or two execution
options) see the same first frame of each experiment. After the first attempt whose outcome differs,
the objects left differ, and so do the scenes: totals over whole experiments then mix the two
depth sources' effect with the scenes each one left itself (docs/dfnet.md#the-standing-job). The
first attempts are the part of two runs that is paired. ``paired_first_attempts`` counts them and
gives the two-sided sign test of the attempts where only one of the two succeeded.
``scripts/compare_trials.py`` is its command line.
"""

from __future__ import annotations

import json
from pathlib import Path

from scipy.stats import binomtest


def first_attempts(experiments: list[dict]) -> dict[int, bool]:
    """Experiment seed -> whether its first attempt succeeded, for the experiments of one depth
    source of a ``grasp_trials.py --json`` file (``runs[depth]["experiments"]``). An experiment
    without attempts (no grasp planned) is left out.

    Raises:
        ValueError: two experiments of the same seed (they would be paired twice).
    """
    out = {}
    for experiment in experiments:
        seed = int(experiment["seed"])
        if seed in out:
            raise ValueError(f"experiment seed {seed} appears twice in one run")
        attempts = experiment["attempt_list"]
        if attempts:
            out[seed] = bool(attempts[0]["success"])
    return out


def paired_first_attempts(a: list[dict], b: list[dict]) -> dict:
    """Compare the first attempts of two runs' experiments on the seeds both ran.

    Args:
        a, b: the experiments of one depth source each (``runs[depth]["experiments"]``).

    Returns:
        ``pairs`` (experiments in both), ``successes_a``/``successes_b``, ``only_a``/``only_b``
        (pairs where only that run's first attempt succeeded) and ``p_value``, the two-sided exact
        sign test of ``only_a`` against ``only_b`` (1.0 when no pair differs).

    Raises:
        ValueError: the runs share no experiment seed (other seeds or protocols: nothing is paired).
    """
    first_a, first_b = first_attempts(a), first_attempts(b)
    common = sorted(set(first_a) & set(first_b))
    if not common:
        raise ValueError("the two runs share no experiment seed: run them with the same seeds and protocol")
    only_a = sum(first_a[s] and not first_b[s] for s in common)
    only_b = sum(first_b[s] and not first_a[s] for s in common)
    p = binomtest(only_a, only_a + only_b).pvalue if only_a + only_b else 1.0
    return {"pairs": len(common), "successes_a": sum(first_a[s] for s in common),
            "successes_b": sum(first_b[s] for s in common), "only_a": only_a, "only_b": only_b,
            "p_value": float(p)}


def run_experiments(path, depth: str | None = None) -> list[dict]:
    """The experiments of one depth source of a ``grasp_trials.py --json`` file (``depth``: its
    only one when None).

    Raises:
        FileNotFoundError: no such file. ValueError: not such a file, or ``depth`` missing or
        ambiguous.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no trials file {path}")
    try:
        runs = json.loads(path.read_text())["runs"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is not a grasp_trials.py --json file ({e})") from None
    if depth is None:
        if len(runs) != 1:
            raise ValueError(f"{path} holds the depth sources {sorted(runs)}: name one")
        depth = next(iter(runs))
    if depth not in runs:
        raise ValueError(f"{path} has no depth source {depth!r} (it has {sorted(runs)})")
    return runs[depth]["experiments"]
