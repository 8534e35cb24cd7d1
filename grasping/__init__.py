"""Point clouds to grasps: detector, labels, collision, NMS, GraspGroup, AP, execution."""

import os

# OpenMP's default spin-waiting makes every parallel torch op wait ~8 ms for a busy second core on
# a shared machine (detection 2.7 s instead of 0.4 s at 2 threads); it must be set before torch
# loads, and an explicit setting by the user wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
