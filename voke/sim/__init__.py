"""The simulated rig: a rendered soft robot on an AprilTag board, seen by two cameras."""
