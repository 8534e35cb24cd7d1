"""envs.paired_trials and scripts/compare_trials.py: first attempts paired by experiment seed."""

import json

import pytest

from envs.paired_trials import first_attempts, paired_first_attempts, run_experiments
from tests.script_loader import load_script


def _experiment(seed: int, *successes: bool) -> dict:
    attempts = [{"success": s} for s in successes]
    return {"seed": seed, "attempt_list": attempts, "num_objects": 3, "num_attempts": len(attempts),
            "num_grasped": sum(successes)}


def test_first_attempts_are_paired_by_seed_and_counted_with_a_sign_test():
    """Seeds 1–10 in both runs (in another order in b), 11 in a only: a's first attempt succeeds on
    1–6, b's on 3–10. Pairs 10; a 6, b 8; only a on 1–2, only b on 7–10: the exact two-sided sign
    test of 2 against 4 of 6 is 0.6875. Later attempts do not count."""
    a = [_experiment(s, s <= 6, True) for s in range(1, 12)]
    b = [_experiment(s, 3 <= s <= 10, False) for s in reversed(range(1, 11))]
    out = paired_first_attempts(a, b)
    assert out == {"pairs": 10, "successes_a": 6, "successes_b": 8, "only_a": 2, "only_b": 4,
                   "p_value": pytest.approx(0.6875)}
    same = paired_first_attempts(a, a)
    assert same["only_a"] == same["only_b"] == 0 and same["p_value"] == 1.0


def test_bad_runs_are_refused():
    with pytest.raises(ValueError, match="twice"):
        first_attempts([_experiment(1, True), _experiment(1, False)])
    assert first_attempts([_experiment(1), _experiment(2, False)]) == {2: False}  # no attempt: left out
    with pytest.raises(ValueError, match="share no experiment seed"):
        paired_first_attempts([_experiment(1, True)], [_experiment(2, True)])


def test_the_script_reads_two_trials_files(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"runs": {"dfnet": {"experiments": [_experiment(1, True), _experiment(2, False)]}}}))
    b.write_text(json.dumps({"runs": {"raw": {"experiments": [_experiment(1, False), _experiment(2, False)]},
                                      "dfnet": {"experiments": [_experiment(1, True), _experiment(2, True)]}}}))
    with pytest.raises(ValueError, match="name one"):
        run_experiments(b)
    with pytest.raises(ValueError, match="no depth source 'gt'"):
        run_experiments(b, "gt")
    with pytest.raises(FileNotFoundError):
        run_experiments(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a grasp_trials"):
        run_experiments(tmp_path / "bad.json")
    load_script("compare_trials").main([str(a), str(b), "--depth-b", "raw"])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["first_attempts"]["only_a"] == 1 and last["first_attempts"]["only_b"] == 0
    assert last["totals"]["a"] == {"objects": 6, "grasped": 1, "attempts": 2}
