"""The validation trials of the DFNet promotion rule: grasp trials on scenes Table V never uses.

Weights are promoted to ``transcg/weights/`` only when they beat the shipped ones on the
validation images *and* in grasp trials on validation scenes (docs/dfnet.md#the-standing-job).
Those trials are fixed here so that every session runs the same ones:

- training-split objects (``split="train"``), never Table V's novel objects;
- 2 experiments of 6 objects at each of the 20 seeds 4242, 4343, …, 6161 (Table V uses seed 0);
- the D435 model at the preview quality, MuJoCo, Table V's planner unless options say otherwise.

``run_validation(opts)`` runs one :class:`envs.run_trials.TrialsOptions` (its depth sources,
planner and execution options) at every seed and pools each depth source's experiments over the
seeds. ``scripts/grasp_trials.py --validation`` is its command line.
"""

from __future__ import annotations

import dataclasses

from envs.run_trials import TrialsOptions, run_in_processes
from grasping.trials import ExperimentRecord

#: The 20 validation seeds (none is Table V's seed 0 or a seed its experiments derive from it).
VALIDATION_SEEDS = tuple(range(4242, 6162, 101))
#: The protocol of one seed: what every validation run shares.
VALIDATION_PROTOCOL = {"experiments": 2, "num_objects": 6, "split": "train", "quality": "preview",
                       "backend": "sim"}


def validation_options(opts: TrialsOptions, seeds=VALIDATION_SEEDS) -> list[TrialsOptions]:
    """``opts`` at each validation seed, with the validation protocol (:data:`VALIDATION_PROTOCOL`)
    in place of its experiments, object count, split, quality and backend.

    Raises:
        ValueError: no seeds, or a seed given twice (its experiments would be counted twice).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("validation trials need at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"validation seeds must be distinct, got {seeds}")
    return [dataclasses.replace(opts, seed=s, **VALIDATION_PROTOCOL) for s in seeds]


def pool_seeds(per_seed: list[dict[str, list[ExperimentRecord]]]) -> dict[str, list[ExperimentRecord]]:
    """``{depth: experiments}`` of each seed's run, pooled into one list per depth source (seed
    order, then experiment order): the totals of the list are the validation figures."""
    pooled: dict[str, list[ExperimentRecord]] = {}
    for run in per_seed:
        for depth, experiments in run.items():
            pooled.setdefault(depth, []).extend(experiments)
    return pooled


def run_validation(opts: TrialsOptions, seeds=VALIDATION_SEEDS, workers: int = 1,
                   progress: bool = True) -> dict[str, list[ExperimentRecord]]:
    """The validation trials of ``opts``' depth sources, pooled over ``seeds``.

    Each experiment runs as its own job in ``workers`` processes
    (:func:`envs.run_trials.run_in_processes`); an experiment's seed alone fixes its scene, frames
    and physics, so the records do not depend on ``workers``.
    """
    return pool_seeds(run_in_processes(validation_options(opts, seeds), workers, progress))
