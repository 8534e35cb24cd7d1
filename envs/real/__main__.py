"""Read-only check of a real-hardware config: ``python -m envs.real CONFIG``.

Loads the config and the hand-eye calibration, connects in dry-run mode (the arm's receive
interface, the camera and the tracker; no control interface, no gripper commands), and prints the
arm's state, whether its TCP is inside the workspace box, one frame's depth statistics and the
tracked targets. The last line is one JSON object. It never moves anything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from envs.real.config import RealConfig
from envs.real.errors import MissingDriverError, RealBackendError, UnsafeMotionError
from envs.real.rig import real_rig
from transcg.cli import cli_errors


def check_rig(config: RealConfig) -> dict:
    """Connect ``config`` as a dry run and summarise what the devices report (read-only)."""
    config = dataclasses.replace(config, execute=False)
    with real_rig(config) as rig:
        T_base_tcp = rig.arm.tcp_pose()
        try:
            rig.arm.safety.check_point(T_base_tcp[:3, 3], "current TCP")
            inside, why = True, ""
        except UnsafeMotionError as exc:
            inside, why = False, str(exc)
        frame = rig.camera.capture()
        valid = frame.depth_m > 0
        tracked = rig.tracker.poses() if rig.tracker is not None else {}
        return {
            "safety_mode": rig.arm.safety_mode(),
            "q_rad": np.round(rig.arm.joint_positions(), 4).tolist(),
            "tcp_xyz_m": np.round(T_base_tcp[:3, 3], 4).tolist(),
            "tcp_inside_workspace": inside, "workspace_problem": why,
            "image_size": [int(frame.rgb.shape[1]), int(frame.rgb.shape[0])],
            "depth_valid_fraction": round(float(valid.mean()), 4),
            "depth_median_m": round(float(np.median(frame.depth_m[valid])), 4) if valid.any() else None,
            "camera_xyz_world_m": np.round(frame.T_world_cam[:3, 3], 4).tolist(),
            "tracked_targets": sorted(tracked),
        }


# a bad config (ValueError), a missing file (OSError), a driver that is not installed or a device
# that does not answer: one `error:` line, as grasp_trials.py --backend real reports them
@cli_errors(also=(MissingDriverError, RealBackendError))
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.real", description=__doc__.splitlines()[0])
    parser.add_argument("config", help="real-hardware config file (.json, or .yaml with PyYAML)")
    args = parser.parse_args(argv)
    summary = check_rig(RealConfig.from_file(args.config))
    for key, value in summary.items():
        print(f"{key:>22}: {value}")
    print(json.dumps(summary))
    return 0 if summary["tcp_inside_workspace"] else 1


if __name__ == "__main__":
    sys.exit(main())
