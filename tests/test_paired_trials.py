"""envs.paired_trials and scripts/compare_trials.py: first attempts paired by experiment seed."""

import json

import pytest

from envs.paired_trials import (beyond_the_oracle, capture_differences, first_attempts, paired_first_attempts,
                                run_experiments, split_by_oracle)
from envs.run_trials import TrialsOptions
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
    assert last["first_attempts"]["capture_differences"] is None  # no config recorded: not checked
    assert last["totals"]["a"] == {"objects": 6, "grasped": 1, "attempts": 2}


def _named(seed: int, names: dict, grasped: list, targets: list) -> dict:
    attempts = [{"success": t in grasped, "target": t} for t in targets]
    return {"seed": seed, "object_names": names, "grasped": grasped, "attempt_list": attempts,
            "num_objects": len(names), "num_attempts": len(attempts), "num_grasped": len(grasped)}


def test_the_objects_beyond_the_oracle_are_set_apart():
    """The oracle grasps the cup in both experiments and the jar in neither (the mug it is never shown);
    the network tries the jar three times, the cup once (grasped), the mug once, and misses once on
    nothing (target None): the jar's attempts are counted apart, the grasp on nothing with the rest."""
    oracle = [_named(1, {"1": "cup", "2": "jar"}, [1], [1, 2, 2]), _named(2, {"1": "jar", "2": "cup"}, [2], [2])]
    assert beyond_the_oracle(oracle) == {"jar"}
    run = [_named(1, {"1": "cup", "2": "jar"}, [1], [2, 1, 2]), _named(2, {"1": "jar", "2": "mug"}, [], [1, 2, None])]
    assert split_by_oracle(run, {"jar"}) == {"beyond": {"objects": 2, "grasped": 0, "attempts": 3},
                                             "rest": {"objects": 2, "grasped": 1, "attempts": 3}}
    assert split_by_oracle(run, set())["rest"] == {"objects": 4, "grasped": 1, "attempts": 6}


def test_the_script_sets_apart_what_the_oracle_never_grasped(tmp_path, capsys):
    names = {"1": "cup", "2": "jar"}
    files = {"a": [_named(1, names, [1], [1, 2])], "b": [_named(1, names, [], [2, 2])],
             "gt": [_named(1, names, [1], [1, 2])]}
    for name, experiments in files.items():
        (tmp_path / f"{name}.json").write_text(json.dumps({"runs": {"gt" if name == "gt" else "dfnet":
                                                                     {"experiments": experiments}}}))
    load_script("compare_trials").main([str(tmp_path / "a.json"), str(tmp_path / "b.json"),
                                        "--oracle", str(tmp_path / "gt.json")])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["oracle"]["beyond"] == ["jar"]
    assert last["oracle"]["a"]["beyond"]["attempts"] == 1 and last["oracle"]["b"]["beyond"]["attempts"] == 2
    assert last["oracle"]["a"]["rest"] == {"objects": 1, "grasped": 1, "attempts": 1}


def test_runs_that_captured_their_frames_differently_are_named():
    """--depth dfnet path-traces only its network's grid of the RGB, a plug-in every pixel: the two
    runs' first frames differ by the image (session 26), as they do by the render quality."""
    builtin = TrialsOptions(depths=("dfnet",)).to_dict()
    plugin = TrialsOptions(depths=("transcg.infer:DepthCompleter,weights=w.safetensors",)).to_dict()
    assert capture_differences(builtin, TrialsOptions(depths=("dfnet",), seed=7).to_dict()) == []
    assert capture_differences(plugin, plugin) == []
    (line,) = capture_differences(plugin, builtin)
    assert "every pixel in a" in line and "320x240 grid" in line
    every = TrialsOptions(depths=("dfnet",), network_rgb=False).to_dict()
    assert len(capture_differences(every, builtin)) == 1 and capture_differences(every, plugin) == []
    (line,) = capture_differences(builtin, {**builtin, "quality": "default"})
    assert line.startswith("quality:")
