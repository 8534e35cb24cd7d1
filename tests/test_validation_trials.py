"""The validation trials of the promotion rule (envs/validation_trials.py, grasp_trials.py --validation)."""

import dataclasses

import pytest

from envs.run_trials import TrialsOptions, run_trials
from envs.validation_trials import VALIDATION_SEEDS, pool_seeds, run_validation, validation_options
from script_loader import load_script


def test_the_twenty_seeds_are_fixed_and_none_is_table_vs():
    assert len(VALIDATION_SEEDS) == 20
    assert VALIDATION_SEEDS[0] == 4242 and VALIDATION_SEEDS[-1] == 6161
    assert 0 not in VALIDATION_SEEDS  # Table V's seed (grasp_trials.py --paper)


def test_options_keep_the_depth_and_planner_and_impose_the_protocol():
    opts = TrialsOptions(experiments=5, num_objects=(7, 8), split="test", quality="default", depths=("dfnet", "raw"),
                         planner={"ray_approach_max_deg": 30.0}, guarded_approach_n=20.0)
    runs = validation_options(opts)
    assert [r.seed for r in runs] == list(VALIDATION_SEEDS)
    for run in runs:
        assert (run.experiments, run.num_objects, run.split, run.quality) == (2, 6, "train", "preview")
        assert run.depths == ("dfnet", "raw") and run.planner == {"ray_approach_max_deg": 30.0}
        assert run.guarded_approach_n == 20.0


@pytest.mark.parametrize("seeds", [(), (1, 2, 1)])
def test_no_seeds_or_a_repeated_seed_is_refused(seeds):
    with pytest.raises(ValueError, match="seed"):
        validation_options(TrialsOptions(), seeds)


def test_pooling_keeps_each_depth_sources_experiments_in_seed_order():
    per_seed = [{"raw": ["r0", "r1"], "gt": ["g0", "g1"]}, {"raw": ["r2", "r3"], "gt": ["g2", "g3"]}]
    assert pool_seeds(per_seed) == {"raw": ["r0", "r1", "r2", "r3"], "gt": ["g0", "g1", "g2", "g3"]}


def test_grasp_trials_refuses_validation_on_the_real_backend(capsys):
    with pytest.raises(SystemExit, match="--validation runs in simulation"):
        load_script("grasp_trials").main(["--validation", "--backend", "real", "--real-config", "x.json"])


@pytest.mark.slow
def test_a_validation_seed_is_the_trials_run_at_that_seed():
    """Pooled over one seed, in two processes, the records are those of grasp_trials.py at that seed
    with the protocol's flags (--split train --experiments 2 --num-objects 6 --quality preview)."""
    opts = TrialsOptions(depths=("gt",), camera="ideal", image_size=(320, 180))
    pooled = run_validation(opts, seeds=(4242,), workers=2, progress=False)["gt"]
    serial = run_trials(dataclasses.replace(opts, seed=4242, experiments=2, num_objects=6, split="train",
                                            quality="preview"), progress=False)["gt"]

    def strip(record):  # the record less its wall times, which depend on the load
        d = record.to_dict()
        d.pop("wall_s")
        d["attempt_list"] = [{k: v for k, v in a.items() if k != "elapsed_s"} for a in d["attempt_list"]]
        return d

    assert [strip(r) for r in pooled] == [strip(r) for r in serial]
