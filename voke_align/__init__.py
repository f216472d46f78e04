"""voke_align: AprilTag-based camera realignment for VOKE rigs."""
