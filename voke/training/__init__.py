"""Training: splits, targets, the mask cache, the loop (single process or DDP), run folders.

The live engine and evaluation load a trained run with :func:`load_run`.
"""

from voke.training.loop import TrainResult, apply_overrides, train, train_inputs
from voke.training.run import LoadedRun, load_run

__all__ = ["LoadedRun", "TrainResult", "apply_overrides", "load_run", "train", "train_inputs"]
