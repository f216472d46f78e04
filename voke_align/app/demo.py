"""What ``voke-align serve --demo`` (``make demo``) serves with, and the model it prepares.

The page needs only the reference, which takes a few rendered frames (:func:`ensure_reference`),
so the demo serves at once. The demo model is prepared meanwhile by :class:`DemoPreparation`, a
worker thread that renders the dataset, proposes crop boxes around the robot and trains; its
progress is a :class:`PrepState`, which the web app shows and :func:`terminal_reporter` prints.

In the cache folder (default ``.cache/demo``):

- ``reference.yaml`` and ``reference.snapshots/``: the simulated cameras' poses measured from the
  tag board at their rig poses, saved like ``voke-align save`` does;
- ``sim-dataset/``: a simulated WaxCast-with-stripes dataset (``DEMO_FRAMES`` frame pairs
  rendered at ``DEMO_DATASET_RATE_HZ`` over several minutes of the robot's motion);
- ``rig-autocrop.yaml``: the simulated rig with crop boxes around the robot proposed from the
  dataset (as the accuracy benchmark does);
- ``run/``: VGG-s-bn (the paper's network) trained on it with the recipe ``DEMO_TRAIN_CONFIG``
  for at most ``DEMO_TRAIN_MINUTES`` minutes.

The work itself is :mod:`voke.prepare`'s (what the benchmark and the commands call too): each
step is skipped when its result exists, and unfinished work (an interrupted first start) is in
``*.partial`` folders: an unfinished dataset is continued from its first missing frame, an
unfinished training resumes from its last finished epoch (``last.pt``). This module keeps the
thread, the progress states and the texts.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TextIO

from voke.prepare import read_metrics_rows

DEMO_ROBOT = "waxcast-stripes"  # built-in names (voke.builtin): the demo runs from any folder
#: The demo model's training recipe: the one place to change it.
DEMO_TRAIN_CONFIG = "vgg-s-bn-cpu"
#: Epochs of the demo model (the recipe's cosine schedule ends with them): 4.7 minutes, masks
#: included, in a first start of the web app on the quiet 2-core reference machine (README).
DEMO_EPOCHS = 30
#: Margin around the robot's silhouettes of the proposed crop boxes (fraction of the box).
DEMO_CROP_MARGIN = 0.1
#: Frame pairs of the demo dataset (``voke-align serve --demo-frames``).
DEMO_FRAMES = 1200
#: The dataset samples the motion at this rate, so that it spans DEMO_FRAMES / rate seconds.
DEMO_DATASET_RATE_HZ = 6.0
#: Training stops before an epoch that would end after this many minutes (``--demo-minutes``;
#: a recipe with a shorter time budget keeps its own).
DEMO_TRAIN_MINUTES = 6.0
#: Frames whose median pose the demo reference holds.
DEMO_REFERENCE_FRAMES = 5
#: The demo's live view refines the network's estimates on the masks with the reference's
#: camera poses (``voke-align serve --demo --refine none`` shows the network's alone).
DEMO_REFINE = "silhouette"

Stage = Literal["starting", "rendering", "cropping", "training", "ready", "failed"]


@dataclass(frozen=True)
class DemoSetup:
    """The files the demo serves with (the run may still be in preparation)."""

    rig_path: Path
    board_path: Path
    robot_path: Path
    reference_path: Path
    run_dir: Path
    #: (start, length) in seconds of the simulated motion that the demo model is tested on
    #: (its test block, never trained on): the demo's live source repeats it.
    motion_window_s: tuple[float, float]


@dataclass(frozen=True)
class PrepState:
    """Where the demo model's preparation stands.

    One snapshot; the worker makes a new one at each step.

    Attributes:
        stage: ``starting``, ``rendering`` (the dataset), ``cropping`` (proposing crop boxes),
            ``training`` (masks, then epochs), ``ready`` or ``failed``.
        frames_done: frame pairs of the dataset rendered so far.
        frames_total: frame pairs the dataset gets.
        epochs_done: training epochs finished.
        epochs_expected: about how many epochs the training runs (None before the first epoch
            when a time budget decides it).
        seconds_left: estimated seconds until the current stage ends, or None.
        val_tip_error_mm: mean validation tip error after the last finished epoch, or None.
        message: ``failed``: the error; ``ready``: what was made.
    """

    stage: Stage = "starting"
    frames_done: int = 0
    frames_total: int = 0
    epochs_done: int = 0
    epochs_expected: int | None = None
    seconds_left: float | None = None
    val_tip_error_mm: float | None = None
    message: str = ""

    @property
    def ready(self) -> bool:
        return self.stage == "ready"

    @property
    def finished(self) -> bool:
        """Ready or failed: nothing more will happen."""
        return self.stage in ("ready", "failed")

    @property
    def percent(self) -> float | None:
        """Progress of the current stage, 0 to 100, or None when it cannot be told."""
        if self.stage == "rendering" and self.frames_total:
            return 100.0 * self.frames_done / self.frames_total
        if self.stage == "training" and self.epochs_expected:
            return 100.0 * min(self.epochs_done / self.epochs_expected, 1.0)
        return None

    def wait_reason(self) -> str:
        """Why the live view waits (empty when ready).

        For example ``the demo model is training: epoch 5 of about 13, 2 min left``.
        """
        if self.stage == "starting":
            return "the demo model is being prepared"
        if self.stage == "rendering":
            return (
                f"the demo dataset is being rendered: {self.frames_done} of "
                f"{self.frames_total} frame pairs{_left(self.seconds_left)}"
            )
        if self.stage == "cropping":
            return "the demo dataset's crop boxes are being proposed"
        if self.stage == "training":
            return f"the demo model is training: {self.epoch_text()}"
        if self.stage == "failed":
            return f"the demo model could not be prepared: {self.message}"
        return ""

    def epoch_text(self) -> str:
        """``epoch 5 of about 13, 2 min left`` (the epoch in progress).

        Or what comes before the first epoch.
        """
        if self.epochs_done == 0 and self.epochs_expected is None:
            return "computing the masks, then the first epoch"
        epoch = self.epochs_done + 1
        if self.epochs_expected is not None:
            epoch = min(epoch, self.epochs_expected)
        of = "" if self.epochs_expected is None else f" of about {self.epochs_expected}"
        return f"epoch {epoch}{of}{_left(self.seconds_left)}"

    def terminal_line(self) -> str:
        """The line :func:`terminal_reporter` prints for this state."""
        if self.stage == "training" and self.epochs_done:
            tip = _tip_text(self.val_tip_error_mm)
            return (
                f"demo: epoch {self.epochs_done} of about {self.epochs_expected} done{tip}"
                f"{_left(self.seconds_left)}"
            )
        if self.stage == "ready":
            return f"demo: {self.message}"
        return f"demo: {self.wait_reason()}"


def _left(seconds: float | None) -> str:
    """``, 2 min left`` (or nothing when unknown)."""
    if seconds is None or not math.isfinite(seconds):
        return ""
    if seconds < 60:
        return ", less than a minute left"
    return f", {round(seconds / 60)} min left"


def _tip_text(tip_mm: float | None) -> str:
    if tip_mm is None or not math.isfinite(tip_mm):
        return ""
    return f", validation tip error {tip_mm:.1f} mm"


def expected_epochs(rows: Sequence[dict], max_epochs: int, budget_min: float | None) -> int:
    """About how many epochs a training runs, judged from its finished epochs' metrics rows.

    The training loop's own plan (:func:`voke.training.recipe.plan_epochs`, which its cosine
    schedule ends with): ``max_epochs``, or fewer when the time budget ends it first, an epoch
    planned only if it would still end within the budget at the last epoch's pace (early
    stopping is not foreseen).
    """
    from voke.config import TrainConfig
    from voke.training.recipe import plan_epochs

    cfg = TrainConfig(max_epochs=max_epochs, time_budget_min=budget_min)
    times_s = [float(r["epoch_time_s"]) for r in rows]
    return plan_epochs(cfg, int(rows[-1]["epoch"]), float(rows[-1]["elapsed_s"]), times_s)


def training_seconds_left(rows: Sequence[dict], epochs_expected: int) -> float:
    """Seconds until ``epochs_expected`` epochs are done, at the last three epochs' mean pace."""
    recent = [float(r["epoch_time_s"]) for r in rows[-3:]]
    remaining = max(0, epochs_expected - int(rows[-1]["epoch"]))
    return remaining * sum(recent) / len(recent)


def terminal_reporter(
    stream: TextIO | None = None, detailed: bool = True
) -> Callable[[PrepState], None]:
    """A :class:`DemoPreparation` listener that prints one line per stage.

    With ``detailed`` also one per epoch and per tenth of the rendering (for logs; on a terminal the
    progress bars show those).
    """
    printed: list[tuple] = []

    def report(state: PrepState) -> None:
        key: tuple = (state.stage,)
        if detailed and state.stage == "rendering" and state.frames_total:
            key += (10 * state.frames_done // state.frames_total,)
        if detailed and state.stage == "training":
            key += (state.epochs_done,)
        if printed and printed[-1] == key:
            return
        printed.append(key)
        print(state.terminal_line(), file=stream or sys.stdout, flush=True)

    return report


class PreparationStoppedError(Exception):
    """Raised inside the worker when :meth:`DemoPreparation.stop` was called."""


class DemoPreparation:
    """Prepares the demo model in a background thread.

    Renders the dataset, proposes crop boxes, trains (or resumes an interrupted training), then
    reports ``ready``.

    Listeners (:meth:`add_listener`) are called in the worker thread with every new
    :class:`PrepState`; they should return quickly. :attr:`state` is the latest one.

    Args:
        cache: the demo's cache folder.
        robot, rig, board: the simulated scene (configs).
        frames: frame pairs of the dataset.
        train_minutes: training time at most.
        epochs_at_most: fewer epochs than :data:`DEMO_EPOCHS` (None: those), for tiny first
            starts.
        progress_bars: show tqdm bars for the rendering, the masks and each epoch.
    """

    def __init__(
        self,
        cache: Path,
        robot,
        rig,
        board,
        *,
        frames: int = DEMO_FRAMES,
        train_minutes: float = DEMO_TRAIN_MINUTES,
        epochs_at_most: int | None = None,
        progress_bars: bool = False,
    ) -> None:
        self.cache = Path(cache)
        self.dataset_dir = self.cache / "sim-dataset"
        self.run_dir = self.cache / "run"
        self.robot, self.rig, self.board = robot, rig, board
        self.frames = frames
        self.train_minutes = train_minutes
        self.epochs_at_most = epochs_at_most
        self.progress_bars = progress_bars
        self._state = PrepState(frames_total=frames)
        self._listeners: list[Callable[[PrepState], None]] = []
        self._lock = threading.Lock()
        self._stop_requested = threading.Event()
        self._finished = threading.Event()
        self._thread: threading.Thread | None = None

    # -- for the app ----------------------------------------------------------------------

    @property
    def state(self) -> PrepState:
        return self._state

    def add_listener(self, listener: Callable[[PrepState], None]) -> None:
        """Call ``listener(state)`` with every new state (in the worker thread)."""
        self._listeners.append(listener)

    def start(self) -> DemoPreparation:
        """Run :meth:`run` in a daemon thread.

        An exiting process does not wait for it: an interrupted training resumes on the next start.
        """
        self._thread = threading.Thread(target=self.run, name="voke-demo-prep", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the worker to stop after the frame pair or epoch in progress."""
        self._stop_requested.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the preparation is ready, failed or stopped; False on timeout."""
        return self._finished.wait(timeout_s)

    def markdown(self) -> str:
        """What the page shows about the preparation."""
        state = self.state
        if state.ready:
            return f"**Demo model**: {state.message}"
        if state.stage == "failed":
            return f"⚠ **Demo model**: {state.wait_reason()} (see the terminal)."
        lines = [
            f"**Preparing the demo model** (first start only; cached in `{self.cache}`): "
            f"{state.wait_reason()}{_tip_text(state.val_tip_error_mm)}.",
            "Meanwhile, practise realigning the simulated cameras below.",
        ]
        return "\n\n".join(lines)

    # -- the worker -----------------------------------------------------------------------

    def run(self) -> None:
        """Prepare everything in this thread (what :meth:`start` runs in the worker)."""
        try:
            if not (self.run_dir / "best.pt").is_file():
                start = time.perf_counter()
                dataset = self._render()
                self._publish(stage="cropping", seconds_left=None)
                rig_path = self._crop(dataset)
                self._train(dataset, rig_path)
                print(f"demo: prepared in {(time.perf_counter() - start) / 60:.1f} min", flush=True)
            self._publish(stage="ready", seconds_left=None, message=self._ready_message())
        except PreparationStoppedError:
            print("demo: preparation stopped; the next start continues it", flush=True)
        except Exception as err:
            traceback.print_exc()
            self._publish(stage="failed", seconds_left=None, message=f"{err}")
        finally:
            self._finished.set()

    def _publish(self, **changes) -> None:
        with self._lock:
            self._state = state = dataclasses.replace(self._state, **changes)
        for listener in list(self._listeners):
            listener(state)

    def _check_stop(self) -> None:
        if self._stop_requested.is_set():
            raise PreparationStoppedError

    def _render(self) -> Path:
        """The demo dataset (:func:`voke.prepare.ensure_sim_dataset`), rendered when missing.

        An unfinished one (``sim-dataset.partial``, left by an interrupted start) is continued from
        its first missing frame.
        """
        from voke.prepare import ensure_sim_dataset

        if self.dataset_dir.is_dir():  # only a complete dataset has its final name
            return self.dataset_dir
        self._publish(stage="rendering", frames_done=0)
        start = time.perf_counter()
        first: list[int] = []  # the first frame this start renders

        def on_frame(done: int, total: int) -> None:
            self._check_stop()
            if not first:
                first.append(done - 1)
            per_frame_s = (time.perf_counter() - start) / (done - first[0])
            self._publish(frames_done=done, seconds_left=(total - done) * per_frame_s)

        ensure_sim_dataset(
            self.dataset_dir,
            self.robot,
            self.rig,
            self.board,
            self.frames,
            rate_hz=DEMO_DATASET_RATE_HZ,
            progress=self.progress_bars,
            on_frame=on_frame,
            log=_log,
        )
        print(
            f"demo: rendered {self.frames} frame pairs in {time.perf_counter() - start:.0f} s "
            f"into {self.dataset_dir}",
            flush=True,
        )
        return self.dataset_dir

    def _crop(self, dataset: Path) -> Path:
        from voke.prepare import ensure_crop_rig

        return ensure_crop_rig(dataset, self.cache / "rig-autocrop.yaml", DEMO_CROP_MARGIN)

    def train_config(self):
        """The recipe ``DEMO_TRAIN_CONFIG`` within this preparation's time and epoch limits."""
        from voke.config import TrainConfig, load_config

        cfg = load_config(DEMO_TRAIN_CONFIG, TrainConfig)
        budget = self.train_minutes
        if cfg.time_budget_min is not None:
            budget = min(budget, cfg.time_budget_min)
        epochs = DEMO_EPOCHS if self.epochs_at_most is None else self.epochs_at_most
        changes = {"time_budget_min": budget, "max_epochs": min(DEMO_EPOCHS, epochs)}
        return dataclasses.replace(cfg, **changes)

    def _train(self, dataset: Path, rig_path: Path) -> None:
        """Train the demo model into ``run/`` (:func:`voke.prepare.ensure_run`).

        Trains through ``run.partial/``, resumed when an earlier start left a checkpoint there.
        """
        from voke.config import load_rig
        from voke.prepare import ensure_run, resumable_epochs

        cfg = self.train_config()
        rows = resumable_epochs(self.run_dir, cfg)
        print(
            f"demo: {'resuming' if rows else 'training'} the demo model ({cfg.net}, "
            f"{DEMO_TRAIN_CONFIG}) for at most {cfg.time_budget_min:g} minutes in all; "
            f"cached in {self.run_dir}",
            flush=True,
        )
        self._publish(stage="training", **self._epoch_fields(rows, cfg))

        def on_epoch(row: dict) -> None:
            rows.append(row)
            self._publish(**self._epoch_fields(rows, cfg))
            self._check_stop()

        ensure_run(
            dataset,
            cfg,
            self.run_dir,
            rig=load_rig(rig_path),
            cache_dir=dataset.parent / "mask-cache",
            progress=self.progress_bars,
            on_epoch=on_epoch,
            log=_log,
        )

    @staticmethod
    def _epoch_fields(rows: Sequence[dict], cfg) -> dict:
        """The PrepState fields that the finished epochs' metrics rows give."""
        if not rows:
            fixed = cfg.max_epochs if cfg.time_budget_min is None else None
            return {"epochs_done": 0, "epochs_expected": fixed, "seconds_left": None}
        expected = expected_epochs(rows, cfg.max_epochs, cfg.time_budget_min)
        return {
            "epochs_done": int(rows[-1]["epoch"]),
            "epochs_expected": expected,
            "seconds_left": training_seconds_left(rows, expected),
            "val_tip_error_mm": float(rows[-1]["val_tip_error_mm"]),
        }

    def _ready_message(self) -> str:
        """The message once the demo model is ready.

        ``ready: trained 7 epochs in 6.1 min, validation tip error 19.4 mm (.cache/demo/run).`` (the
        best epoch's error: ``best.pt`` holds its weights).
        """
        rows = read_metrics_rows(self.run_dir)
        if not rows:
            return f"ready ({self.run_dir})."
        best = min(rows, key=lambda r: r["val_loss"])
        epochs = f"{len(rows)} epoch{'s' if len(rows) > 1 else ''}"
        return (
            f"ready: trained {epochs} in {rows[-1]['elapsed_s'] / 60:.1f} min"
            f"{_tip_text(best['val_tip_error_mm'])} ({self.run_dir})."
        )


def _log(message: str) -> None:
    """What :mod:`voke.prepare` says about the demo's files, on the terminal."""
    print(f"demo: {message}", flush=True)


def ensure_reference(
    path: Path, robot, rig, board, *, n_frames: int = DEMO_REFERENCE_FRAMES
) -> Path:
    """The simulated cameras' reference poses in ``path``, measured when it is missing."""
    from voke.geometry import rig_intrinsics
    from voke.sim.rig import SimRig
    from voke_align.realign import detect_frames, measure_rig, save_rig_reference

    if path.is_file():
        return path
    intrinsics = rig_intrinsics(rig)
    images = {name: [] for name in intrinsics}
    with SimRig(robot, rig, board) as sim:
        for i in range(n_frames):
            frame = sim.render(i / 30.0)
            for name in intrinsics:
                images[name].append(frame.images[name])
    frames = detect_frames(images, board, intrinsics, labels={name: name for name in intrinsics})
    save_rig_reference(path, rig, board, measure_rig(frames, board, intrinsics), frames)
    print(f"demo: saved the simulated cameras' poses as the reference {path}", flush=True)
    return path


def demo_setup(
    cache: Path,
    rig_path: Path,
    board_path: Path,
    *,
    robot_path: Path | None = None,
    frames: int = DEMO_FRAMES,
    train_minutes: float = DEMO_TRAIN_MINUTES,
    epochs_at_most: int | None = None,
    progress_bars: bool = False,
) -> tuple[DemoSetup, DemoPreparation]:
    """The demo's files and the (not yet started) preparation of its model.

    Makes the reference when it is missing (a few rendered frames); everything else is the
    preparation's work.

    Raises:
        ValueError: the rig is not simulated.
    """
    from voke.config import load_board, load_rig, load_robot

    robot_path = Path(robot_path or DEMO_ROBOT)
    robot, rig, board = load_robot(robot_path), load_rig(rig_path), load_board(board_path)
    if any(cam.source != "sim" for cam in rig.cameras):
        raise ValueError(f"--demo needs a simulated rig (source: sim), {rig_path} is not one")
    cache.mkdir(parents=True, exist_ok=True)
    reference = ensure_reference(cache / "reference.yaml", robot, rig, board)
    preparation = DemoPreparation(
        cache,
        robot,
        rig,
        board,
        frames=frames,
        train_minutes=train_minutes,
        epochs_at_most=epochs_at_most,
        progress_bars=progress_bars,
    )
    window = held_out_window_s(frames, DEMO_DATASET_RATE_HZ, preparation.train_config())
    setup = DemoSetup(rig_path, board_path, robot_path, reference, preparation.run_dir, window)
    return setup, preparation


def held_out_window_s(frames: int, rate_hz: float, cfg) -> tuple[float, float]:
    """The test block of a dataset of ``frames`` pairs at ``rate_hz`` split by recipe ``cfg``.

    Returns:
        (start, length) in seconds of the motion, from the first test frame to one frame past
        the last.
    """
    import numpy as np

    from voke.training.splits import recipe_split, split_indices

    time_s = np.arange(frames) / rate_hz
    test = split_indices(recipe_split(time_s, None, cfg))["test"]
    if len(test) == 0 or test.max() - test.min() + 1 != len(test):
        raise ValueError(
            f"the recipe's split of a {frames}-frame demo dataset has no single test block "
            "(the demo repeats the motion the model was tested on; use split: blocks)"
        )
    return float(time_s[test.min()]), float((test.max() - test.min() + 1) / rate_hz)
