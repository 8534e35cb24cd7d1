"""What ``make demo`` runs: a short simulated grasping-trial run with the paper's protocol.

It is ``scripts/grasp_trials.py`` with a short configuration (see DEMO_ARGS) that finishes in a
few minutes on a 2-core machine, plus an explanation of what is happening. Extra arguments are
passed on (e.g. ``python scripts/demo.py --experiments 5 --num-objects 7-8`` for the paper's size).
Results go to ``runs/demo/`` (trials.json, trials.csv, strip/ with one image per attempt, and
demo.rrd, every attempt in 3D for the Rerun viewer: docs/visual_logs.md).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from transcg.cli import cli_errors

REPO = Path(__file__).resolve().parents[1]

OUT = REPO / "runs" / "demo"
DEMO_ARGS = ["--experiments", "1", "--num-objects", "4", "--depth", "raw,inpaint,dfnet,gt", "--camera", "d435",
             "--quality", "preview", "--seed", "0",
             "--json", str(OUT / "trials.json"), "--csv", str(OUT / "trials.csv"), "--strip", str(OUT / "strip"),
             "--rerun", str(OUT / "demo.rrd")]

EXPLANATION = """\
TransCG-Sim demo: grasping transparent objects with the TransCG paper's protocol (Table V), simulated.

The experiment places 4 objects at random on a table, drawn only from the 12 held-out (novel) test
objects, in front of a simulated UR5e with a Robotiq 2F-85. Grasps are judged by the jaw opening at
their contacts, so rims of cups and bowls, necks of bottles and walls of containers fit the 85 mm
gripper. A fixed D435-like active-stereo camera (Mitsuba 3 rendering, infrared dot pattern, stereo
matching) captures RGB and raw depth, which fails on glass as real sensors do. The grasping pipeline
turns a depth map into a point cloud, plans grasps with the analytic antipodal planner
(grasping/baseline.py, no training needed) and executes the best collision-free, reachable grasp in
MuJoCo (pre-grasp, approach, close, lift 15 cm, hold); like a real UR5e, the arm makes a protective
stop only on contact force (150 N) or when it pushes an object away, not on any touch. A lifted
object is carried to a drop point off the table area; grasping repeats until the table is clear or
one object has failed 3 times.

The same scene is run four times with different depth given to the planner:
  raw      the sensor's depth as captured (holes and wrong depth on glass)
  inpaint  the classical baseline: OpenCV inpainting of the missing pixels
  dfnet    DFNet-completed depth (the shipped weights, trained on the simulator's own data)
  gt       the simulator's exact depth (an oracle: the upper bound depth completion aims at)
The table prints the paper's success rate (objects / attempts), ours (successful attempts /
attempts), the completion rate (grasped objects / objects) and Wilson 95 % intervals.
`python scripts/grasp_trials.py --paper` runs the paper-sized comparison (docs/table_v_sim.md).
Every attempt (the scene, the three depths as 3D clouds, the candidate and chosen grasps, the arm's
motion) is recorded in runs/demo/demo.rrd: open it with `.venv/bin/rerun runs/demo/demo.rrd`.
"""


@cli_errors
def main(argv=None) -> int:
    """Print the explanation, run ``scripts/grasp_trials.py`` with ``DEMO_ARGS`` + ``argv``; its exit code."""
    extra = list(sys.argv[1:] if argv is None else argv)
    if {"-h", "--help"} & set(extra):  # the options are grasp_trials.py's: show them, run nothing
        return subprocess.run([sys.executable, str(REPO / "scripts" / "grasp_trials.py"), "--help"]).returncode
    print(EXPLANATION, flush=True)
    args = DEMO_ARGS + extra
    print("running: python scripts/grasp_trials.py " + " ".join(args), flush=True)
    start = time.perf_counter()
    # the trials script is a front end of its own: run it as one, with this interpreter
    code = subprocess.run([sys.executable, str(REPO / "scripts" / "grasp_trials.py"), *args]).returncode
    if code == 0:
        print(f"\ndemo finished in {time.perf_counter() - start:.0f} s; results in {OUT}/ "
              f"(trials.json, trials.csv, strip/*.png, demo.rrd: .venv/bin/rerun {OUT / 'demo.rrd'})")
    return code


if __name__ == "__main__":
    sys.exit(main())
