"""Every command-line entry point (``scripts/*.py``, ``python -m`` of every package with a
``__main__``) answers bad input with one line: exit status != 0, the last line of stderr starts
with ``error:``, no traceback.

Each entry point runs in a process of its own on an argument that fails before any heavy work (a
missing file, a value out of range). A fresh interpreter per entry point would cost an import of
torch each (about 2 CPU s): here one driver process imports what they share once and forks a child
per entry point, which runs it as ``python`` would (``runpy`` with ``__name__ == "__main__"``, and
the interpreter's own rule for ``SystemExit``: an int is the status, anything else is printed to
stderr with status 1, an uncaught exception prints its traceback). Two entry points also run in a
fresh interpreter, so that the driver is checked against the real thing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: entry point -> (argv builder from a scratch folder, a pattern the error line must contain).
#: "scripts/x.py" runs the script; "-m pkg" runs the package's __main__.
ROWS = {
    "scripts/bench_capture.py": (lambda t: ["--baseline", f"{t}/no_tree"], "no_tree"),
    "scripts/bench_dfnet.py": (lambda t: ["--weights", f"{t}/none.safetensors"], "none.safetensors"),
    "scripts/bench_grasp.py": (lambda t: ["--weights", f"{t}/none.safetensors"], "none.safetensors"),
    "scripts/bench_render.py": (lambda t: ["--repeats", "0"], "--repeats must be >= 1"),
    "scripts/bench_render_noise.py": (lambda t: ["--repeats", "0"], "--repeats"),
    "scripts/bench_rerun.py": (lambda t: ["--depth", "nonsense"], "nonsense"),
    "scripts/bench_robot.py": (lambda t: ["--repeats", "0"], "repeats must be >= 1"),
    "scripts/bench_sensors.py": (lambda t: ["--repeats", "0"], "--repeats"),
    "scripts/bench_trials.py": (lambda t: ["--depth", "nonsense"], "nonsense"),
    "scripts/calibrate_int8.py": (lambda t: ["--data-root", f"{t}/no_data"], "no_data"),
    "scripts/compare_dfnet.py": (lambda t: ["--data-root", f"{t}/no_data", "--weights", f"{t}/none.safetensors"],
                                 "no_data|none.safetensors"),
    "scripts/compare_network_rgb.py": (lambda t: ["--data-root", f"{t}/no_data"], "no_data"),
    "scripts/compare_trials.py": (lambda t: [f"{t}/no_a.json", f"{t}/no_b.json"], "no_a.json"),
    "scripts/completion_sweep.py": (lambda t: ["--workers", "0"], "--workers must be >= 1"),
    "scripts/collect.py": (lambda t: ["--backend", "real", "--out", f"{t}/c", "--real-config", f"{t}/none.json"],
                           "none.json"),
    "scripts/convert_official_dfnet.py": (lambda t: [f"{t}/ckpt.pth", "--out", f"{t}/w.safetensors"], "ckpt.pth"),
    "scripts/demo.py": (lambda t: ["--objects-dir", f"{t}/no_meshes"], "no_meshes"),
    "scripts/eval_dfnet.py": (lambda t: ["--data-root", f"{t}/no_data"], "no_data"),
    "scripts/eval_grasp.py": (lambda t: ["--source", "detector", "--weights", f"{t}/none.safetensors"],
                              "none.safetensors"),
    "scripts/export_dfnet_sample.py": (lambda t: ["--data-root", f"{t}/no_data", "--out", f"{t}/s.npz"], "no_data"),
    "scripts/export_heldout_sample.py": (lambda t: ["--data-root", f"{t}/no_data", "--out", f"{t}/h.npz"], "no_data"),
    "scripts/export_objects.py": (lambda t: ["--out", f"{t}/a_file/objects"], "a_file"),
    "scripts/generate_dataset.py": (lambda t: ["--out", f"{t}/ds", "--workers", "0"], "workers must be"),
    "scripts/grasp_trials.py": (lambda t: ["--objects-dir", f"{t}/no_meshes", "--no-progress"], "no_meshes"),
    "scripts/recalibrate_bn.py": (lambda t: ["--weights", f"{t}/none.safetensors", "--out", f"{t}/w.safetensors"],
                                  "none.safetensors"),
    "scripts/record_cpu_reference.py": (lambda t: ["--check", "--reference", f"{t}/none.npz"], "none.npz"),
    "scripts/sensor_report.py": (lambda t: ["--out", f"{t}/r", "--distances", "-1"], "distances"),
    "scripts/ship_dfnet.py": (lambda t: ["--run", str(t), "--eval", f"{t}/eval.json", "--out", f"{t}/w.safetensors"],
                              "eval.json|best"),
    "scripts/train_dfnet.py": (lambda t: ["--data-root", f"{t}/no_data", "--out-dir", f"{t}/run"], "no_data"),
    "scripts/train_grasp.py": (lambda t: ["train", "--data", f"{t}/no_data", "--out", f"{t}/o"], "no_data"),
    "scripts/view_dataset.py": (lambda t: [f"{t}/no_data"], "no_data"),
    "-m envs.real": (lambda t: [f"{t}/unknown_key.json"], r"unknown keys \['speed'\]"),
}

#: Run by the driver process: import what the entry points share, fork one child per entry point.
DRIVER = r'''
import json, os, runpy, signal, sys, tempfile, traceback
import numpy, scipy.spatial, cv2, torch, trimesh  # shared: imported once, before any fork (no threads yet)
jobs, scratch, timeout_s = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3])

def child(target, argv, err_path):
    fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd, 2)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    signal.alarm(timeout_s)
    os.chdir(scratch)
    code = 0
    try:
        if target.startswith("-m "):
            sys.argv = [target[3:], *argv]
            runpy.run_module(target[3:], run_name="__main__", alter_sys=True)
        else:
            sys.argv = [target, *argv]
            runpy.run_path(target, run_name="__main__")
    except SystemExit as exc:  # what the interpreter does with it
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

running, results, queue = {}, {}, list(jobs.items())
while queue or running:
    while queue and len(running) < max(1, min(2, os.cpu_count() or 1)):
        name, (target, argv) = queue.pop(0)
        err_path = os.path.join(scratch, f"stderr-{len(results) + len(running)}.txt")
        pid = os.fork()
        if pid == 0:
            child(target, argv, err_path)
        running[pid] = (name, err_path)
    pid, status = os.wait()
    name, err_path = running.pop(pid)
    with open(err_path) as fh:
        results[name] = {"status": os.waitstatus_to_exitcode(status), "stderr": fh.read()}
print(json.dumps(results))
'''


def _entry_points() -> list[str]:
    scripts = [f"scripts/{p.name}" for p in sorted((ROOT / "scripts").glob("*.py"))]
    mains = [p.parent.relative_to(ROOT) for p in sorted(ROOT.glob("*/**/__main__.py")) if ".venv" not in p.parts]
    return scripts + [f"-m {'.'.join(m.parts)}" for m in mains]


def _scratch(tmp: Path) -> Path:
    (tmp / "a_file").write_text("x")
    data = {"arm": {"robot_ip": "192.168.1.10"}, "calibration_path": "calib.json", "speed": 1,
            "safety": {"workspace_min_m": [-0.8, -0.5, 0.02], "workspace_max_m": [-0.2, 0.3, 0.6]}}
    (tmp / "unknown_key.json").write_text(json.dumps(data))
    return tmp


def _env() -> dict:
    return {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict:
    """Entry point -> {"status", "stderr"}, every one run on its bad argument."""
    scratch = _scratch(tmp_path_factory.mktemp("entry_points"))
    jobs = {name: (name if name.startswith("-m ") else str(ROOT / name), argv(scratch))
            for name, (argv, _) in ROWS.items() if name in _entry_points()}
    done = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(jobs), str(scratch), "240"], capture_output=True,
                          text=True, env=_env(), cwd=scratch, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return {"scratch": str(scratch), **json.loads(done.stdout.strip().splitlines()[-1])}


def test_every_entry_point_has_a_row():
    """A new script or ``__main__`` needs a bad-input row here."""
    assert sorted(_entry_points()) == sorted(ROWS)


def _check(name: str, status: int, stderr: str) -> None:
    import re

    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert status != 0, f"{name} exited 0 on a bad argument: {stderr[-1500:]}"
    assert "Traceback" not in stderr, f"{name} printed a traceback:\n{stderr[-3000:]}"
    assert lines and lines[-1].startswith("error: "), f"{name}'s last line is not one error: line: {lines[-3:]}"
    assert re.search(ROWS[name][1], lines[-1]), f"{name}: {lines[-1]!r} does not say {ROWS[name][1]!r}"


@pytest.mark.parametrize("name", list(ROWS))
def test_bad_input_is_one_error_line(outcomes, name):
    if name not in outcomes:
        pytest.skip(f"{name} is not in this checkout")
    _check(name, outcomes[name]["status"], outcomes[name]["stderr"])


@pytest.mark.parametrize("name", ["-m envs.real", "scripts/generate_dataset.py"])
def test_a_fresh_interpreter_says_the_same(tmp_path, outcomes, name):
    """The driver's children behave as ``python`` itself: same status, same last line."""
    scratch = _scratch(tmp_path)
    argv = ROWS[name][0](scratch)
    cmd = [sys.executable, *name.split()] if name.startswith("-m ") else [sys.executable, str(ROOT / name)]
    done = subprocess.run([*cmd, *argv], capture_output=True, text=True, env=_env(), cwd=scratch, timeout=300)
    _check(name, done.returncode, done.stderr)
    last = lambda text, folder: text.strip().splitlines()[-1].replace(str(folder), "<scratch>")  # noqa: E731
    assert done.returncode == outcomes[name]["status"]
    assert last(done.stderr, scratch) == last(outcomes[name]["stderr"], outcomes["scratch"])
