"""A TransCG-layout dataset as a Rerun recording: each sample a step, the objects' meshes at their poses.

    python scripts/view_dataset.py data/sim --out runs/sim.rrd                  # every scene
    python scripts/view_dataset.py data/sim --scene 3 --scene 7 --max-views 20  # two scenes, 20 views each
    rerun runs/sim.rrd                                                           # open it in the viewer

Per camera (``d435``, ``l515``) in its own frame: the pinhole with the dataset's intrinsics, RGB, raw
and ground-truth depth (their point clouds in 3D), the transparent mask, the failure labels of a
simulated dataset and the object meshes at their poses (``envs/rerun_dataset.py``,
docs/visual_logs.md). Needs the viz extra: ``pip install -e '.[viz]'``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from transcg.cli import cli_errors, positive_int


@cli_errors
def main(argv=None) -> dict:
    """Write the recording; returns what was logged (also printed as JSON)."""
    from envs.rerun_dataset import record_dataset

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", help="the dataset's root folder (metadata.json, scene*/)")
    p.add_argument("--scene", type=int, action="append", help="a scene id to record (repeatable; default: all)")
    p.add_argument("--cameras", type=int, nargs="+", default=[1, 2], choices=(1, 2), help="1 = D435, 2 = L515")
    p.add_argument("--max-views", type=positive_int, help="at most this many views per scene and camera")
    p.add_argument("--out", help="the .rrd file (default: <root>/dataset.rrd)")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.root) / "dataset.rrd"
    summary = record_dataset(args.root, out, args.scene, tuple(args.cameras), args.max_views)
    print(f"wrote {out}: {summary['samples']} samples of {len(summary['scenes'])} scenes, {summary['meshes']} meshes")
    print(json.dumps({"out": str(out), **summary}))
    return summary


if __name__ == "__main__":
    main()
