"""Two grasp-trial runs on the same scenes, compared attempt for attempt where they can be.

An experiment's seed fixes its scene, so two runs of the same seeds (two networks, or two execution
options) see the same first frame of each experiment. After the first attempt whose outcome differs,
the objects left differ, and so do the scenes: totals over whole experiments then mix the two
depth sources' effect with the scenes each one left itself (docs/dfnet.md#the-standing-job). The
first attempts are the part of two runs that is paired. ``paired_first_attempts`` counts them and
gives the two-sided sign test of the attempts where only one of the two succeeded.

A run of the oracle (``--depth gt``) on the same seeds tells which objects the gripper cannot take
even with perfect depth (lidded jars wider than its stroke slip or close on nothing):
``beyond_the_oracle`` names them and ``split_by_oracle`` counts what a run spent on them, so that a
comparison of two depth sources is read on the objects that depth can decide.
The pairing holds only where both runs captured the same first frame: ``capture_differences``
names what differs in how they captured it (the RGB that the sim path-traces, the quality, the
camera), which alone changes many first attempts (docs/dfnet.md, session 26).
``scripts/compare_trials.py`` is the command line of all three.
"""

from __future__ import annotations

import json
from dataclasses import fields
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


def beyond_the_oracle(oracle: list[dict]) -> set[str]:
    """Names of the objects that the oracle's experiments presented and never grasped.

    Args:
        oracle: the experiments of an oracle run (``runs["gt"]["experiments"]``): each with
            ``object_names`` (object key -> catalogue name) and ``grasped`` (the keys it grasped).
    """
    presented, grasped = set(), set()
    for experiment in oracle:
        names = experiment["object_names"]
        presented |= set(names.values())
        grasped |= {names[str(key)] for key in experiment["grasped"]}
    return presented - grasped


def split_by_oracle(experiments: list[dict], beyond: set[str]) -> dict:
    """What one run spent on the objects in ``beyond`` and what it did with the rest.

    Returns:
        ``beyond`` and ``rest``, each ``{"objects", "grasped", "attempts"}``: objects presented,
        objects grasped, and attempts aimed at them (an attempt whose target is no object, a grasp
        on nothing, counts in ``rest``).
    """
    out = {part: {"objects": 0, "grasped": 0, "attempts": 0} for part in ("beyond", "rest")}
    for experiment in experiments:
        names = experiment["object_names"]
        grasped = {str(key) for key in experiment["grasped"]}
        for key, name in names.items():
            part = out["beyond" if name in beyond else "rest"]
            part["objects"] += 1
            part["grasped"] += key in grasped
        for attempt in experiment["attempt_list"]:
            out["beyond" if names.get(str(attempt["target"])) in beyond else "rest"]["attempts"] += 1
    return out


def capture_differences(a: dict, b: dict) -> list[str]:
    """What differs in how two runs captured their frames, one line per difference; empty if nothing.

    Args:
        a, b: the ``config`` of two ``grasp_trials.py --json`` files (``TrialsOptions.to_dict``).

    The RGB is compared as rendered: ``--depth dfnet`` path-traces only the pixels its network
    reads (``TrialsOptions.rgb_grid``), a plug-in every pixel, and a network fed one image or the
    other gives other depth in its last bits, enough to change a grasp.
    """
    from envs.run_trials import TrialsOptions  # the trials' stack: only when two runs are compared

    names = {f.name for f in fields(TrialsOptions)}
    grids = [TrialsOptions(**{k: v for k, v in c.items() if k in names}).rgb_grid() for c in (a, b)]
    out = [f"RGB path-traced {_grid_words(grids[0])} in a, {_grid_words(grids[1])} in b"] if grids[0] != grids[1] else []
    for key in ("camera", "quality", "image_size", "backend", "engine"):
        if a.get(key) != b.get(key):
            out.append(f"{key}: {a.get(key)} in a, {b.get(key)} in b")
    return out


def _grid_words(grid) -> str:
    return "at every pixel" if grid is None else f"on the {grid[0]}x{grid[1]} grid of a network's working size"


def run_config(path) -> dict | None:
    """The ``config`` of a ``grasp_trials.py --json`` file, None if it records none."""
    config = json.loads(Path(path).read_text()).get("config")
    return config if isinstance(config, dict) else None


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
