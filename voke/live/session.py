"""A live session: a trained run, a source spec and sink specs wired into a running pipeline.

``voke live`` is :func:`open_session` + :meth:`LiveSession.run`; the web app can use
:func:`open_session` with ``keep_images=True`` and drive ``session.pipeline`` itself
(``start()``, ``latest()``, ``stats()``, ``stop()``).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from voke.config import BoardConfig, LiveConfig, RigConfig, RobotConfig
from voke.live.backend_choice import BackendChoice, choose_backend
from voke.live.pipeline import Estimate, Estimator, Pipeline, PipelineStats, SilhouetteRefiner


def _simulated(rig: RigConfig | None) -> RigConfig | None:
    """``rig`` when every camera has a simulated pose (a simulated dataset's rig), else None."""
    if rig is not None and all(c.sim_pose is not None for c in rig.cameras):
        return rig
    return None


class SummarySink:
    """Keeps per-estimate latency and (with ground truth) tip error for the end summary.

    For refined estimates also the network's own tip error, the fit residuals and the doubtful
    count.
    """

    name = "summary"

    def __init__(self, tip_index: int) -> None:
        self.tip_index = tip_index
        self.latency_ms: list[float] = []
        self.tip_error_mm: list[float] = []
        self.raw_tip_error_mm: list[float] = []
        self.residual_px: list[float] = []
        self.doubtful = 0
        self._lock = threading.Lock()

    def send(self, estimate: Estimate) -> None:
        with self._lock:
            self.latency_ms.append(estimate.latency_s * 1e3)
            if estimate.refinement is not None:
                self.residual_px.append(estimate.refinement.worst_residual_px())
                self.doubtful += int(estimate.doubtful)
            if estimate.truth is not None:
                truth = np.asarray(estimate.truth.keypoints, dtype=float)[self.tip_index]
                if np.all(np.isfinite(truth)):
                    error = np.linalg.norm(estimate.keypoints[self.tip_index] - truth)
                    self.tip_error_mm.append(float(error * 1e3))
                    if estimate.raw_keypoints is not None:
                        raw = np.linalg.norm(estimate.raw_keypoints[self.tip_index] - truth)
                        self.raw_tip_error_mm.append(float(raw * 1e3))

    def close(self) -> None:
        """Nothing to release."""


@dataclass
class LiveSession:
    """A wired-up live pipeline.

    Attributes:
        pipeline: the pipeline (not started).
        estimator: the run's estimator (preprocessing, back-end, decoding).
        backend: the back-end name.
        sinks: the sinks from the specs.
        summary: the summary sink (latency and tip error of every estimate).
        backend_choice: what ``backend: auto`` timed and compared (None for a named one).
    """

    pipeline: Pipeline
    estimator: Estimator
    backend: str
    sinks: list = field(default_factory=list)
    summary: SummarySink | None = None
    backend_choice: BackendChoice | None = None

    def run(
        self,
        on_status: Callable[[PipelineStats], None] | None = None,
        status_every_s: float = 0.5,
    ) -> dict:
        """Run to the end (frames, source exhausted, Ctrl-C, SIGTERM); returns :meth:`report`.

        Every sink is closed on the way out, whatever ended the run (a recorder's file is then
        in place), even when closing another sink failed; the first such failure is raised.
        """
        try:
            stats = self.pipeline.run(on_status, status_every_s)
        finally:
            close = getattr(self.estimator.mask_fn, "close", None)
            if close is not None:
                close()
            close_all(self.sinks)
        return self.report(stats)

    def report(self, stats: PipelineStats) -> dict:
        """The end-of-run figures.

        Counts, rates, latency (whole run, first and last tenth), drops, stage medians, sink counts,
        tip error when the source has ground truth.
        """
        latency = np.asarray(self.summary.latency_ms if self.summary else [], dtype=float)
        tenth = max(1, len(latency) // 10)
        report = {
            "estimates": stats.estimates,
            "captured": stats.captured,
            "elapsed_s": stats.elapsed_s,
            "fps": stats.estimates / stats.elapsed_s if stats.elapsed_s > 0 else 0.0,
            "backend": self.backend,
            "backend_choice": self.backend_choice.summary() if self.backend_choice else None,
            "latency_ms": {
                "median": float(np.median(latency)) if len(latency) else float("nan"),
                "p90": float(np.percentile(latency, 90)) if len(latency) else float("nan"),
                "max": float(latency.max()) if len(latency) else float("nan"),
                "first_tenth_median": float(np.median(latency[:tenth]))
                if len(latency)
                else float("nan"),
                "last_tenth_median": float(np.median(latency[-tenth:]))
                if len(latency)
                else float("nan"),
            },
            "dropped": dict(stats.dropped),
            "source_dropped": stats.source_dropped,
            "stage_ms": stats.stage_ms,
            "sinks": {
                getattr(s, "name", type(s).__name__): {
                    "sent": getattr(s, "sent", getattr(s, "rows", None)),
                    "dropped": getattr(s, "dropped", 0) + stats.sink_dropped.get(s.name, 0),
                }
                for s in self.sinks
            },
        }
        if self.summary and self.summary.tip_error_mm:
            errors = np.asarray(self.summary.tip_error_mm)
            report["tip_error_mm"] = {"mean": float(errors.mean()), "max": float(errors.max())}
        if self.summary and self.summary.raw_tip_error_mm:
            errors = np.asarray(self.summary.raw_tip_error_mm)
            report["raw_tip_error_mm"] = {"mean": float(errors.mean()), "max": float(errors.max())}
        if self.summary and self.summary.residual_px:
            residual = np.asarray(self.summary.residual_px)
            report["refine"] = {
                "residual_px_median": float(np.median(residual)),
                "residual_px_p90": float(np.percentile(residual, 90)),
                "doubtful": self.summary.doubtful,
            }
        return report


def open_session(
    run_dir: str | os.PathLike,
    source: str,
    sinks: Sequence[str] = (),
    *,
    live: LiveConfig | None = None,
    backend: str | None = None,
    rig: RigConfig | None = None,
    board: BoardConfig | None = None,
    robot: RobotConfig | None = None,
    rate_hz: float | None = None,
    frames: int | None = None,
    lossless: bool = False,
    keep_images: bool = False,
    overwrite: bool = False,
    extra_sinks: Sequence = (),
    reference: str | os.PathLike | None = None,
) -> LiveSession:
    """Load a run, open the source and the sinks, and build the pipeline.

    Args:
        run_dir: the trained run.
        source: a source spec (:func:`voke.sources.open_source`).
        sinks: sink specs (:func:`voke.live.sinks.open_sink`).
        live: queue size, pairing skew, camera timeout, reconnect, back-end, threads.
        backend: overrides ``live.backend``.
        rig: the cameras (default: the run's rig; sim: the run's rig when it is simulated).
        board: the tag board (sim only).
        robot: the simulated robot (default: the run's).
        rate_hz: source rate (see :func:`voke.sources.open_source`).
        frames: stop after this many estimates.
        lossless: never drop frames (offline replay).
        keep_images: keep the latest images and masks (for views).
        overwrite: let recorders (CSV, MCAP) replace earlier recordings of their kind.
        extra_sinks: sink objects to add (e.g. the web app's ``ViserViewSink``).
        reference: the cameras' poses for ``live.refine = silhouette``, a file saved by
            ``voke-align save`` (default: the source rig's simulated poses).

    Raises:
        ValueError: a bad sink spec, two sinks on one target, a run or source that cannot be
            used (checked before anything is loaded or written, sinks first).
        OSError: a recording's file exists (FileExistsError), is a folder, or its folder does
            not exist.
    """
    from voke.live.sinks import check_sink_targets, open_sink
    from voke.live.sinks.registry import sinks_want_scene
    from voke.live.sinks.scene import session_scene
    from voke.sources import open_source
    from voke.training import load_run
    from voke.training.targets import tip_index

    check_sink_targets(sinks, overwrite)
    live = live or LiveConfig()
    backend = backend or live.backend
    run_dir = Path(run_dir)
    run = load_run(run_dir)
    run.check_fits(f"source {source!r}", robot=robot, rig=rig)
    is_sim = source.split(":", 1)[0] == "sim"
    source_rig = rig or (_simulated(run.rig) if is_sim else run.rig)
    if is_sim and source_rig is None:
        raise ValueError(
            f"{run_dir}: the run's rig has no simulated camera poses; pass a simulated rig "
            f"(--rig configs/rigs/sim.yaml)"
        )
    refiner = live_refiner(run, live, source_rig, reference) if live.refine != "none" else None
    choice = None
    if backend == "auto":  # timed on the run's own network and test frames
        choice = choose_backend(run, live.threads, tolerance_mm=live.backend_tolerance_mm)
    forward = choice.backend if choice else backend
    estimator = Estimator.from_run(run, forward, live.threads, refiner=refiner)
    pcc_sections = run.robot.n_sections if run.kind == "pcc" else 0
    opened = []
    frame_source = None
    try:
        scene = session_scene(run, source_rig, reference) if sinks_want_scene(sinks) else None
        for spec in sinks:
            opened.append(open_sink(spec, run.robot.keypoint_names, pcc_sections, overwrite, scene))
        frame_source = open_source(
            source,
            camera_names=run.cameras,
            rig=source_rig,
            robot=robot or run.robot,
            board=board,
            live=live,
            rate_hz=rate_hz,
        )
        replayed = getattr(frame_source, "dataset", None)
        if replayed is not None:  # a dataset replay must hold the run's robot
            meta = replayed.meta
            run.check_fits(str(replayed.root), robot=meta.robot, keypoints=meta.keypoints)
    except BaseException:
        if frame_source is not None:
            frame_source.close()
        for sink in opened:  # nothing ran: recorders remove their unfinished files
            getattr(sink, "discard", sink.close)()
        raise
    summary = SummarySink(tip_index(run.robot))
    pipeline = estimator.pipeline(
        frame_source,
        sinks=[*opened, *extra_sinks, summary],
        queue_size=live.queue_size,
        lossless=lossless,
        keep_images=keep_images or any(getattr(s, "wants_images", False) for s in opened),
        max_estimates=frames,
    )
    return LiveSession(
        pipeline, estimator, choice.name if choice else backend, opened, summary, choice
    )


def close_all(sinks: Sequence) -> None:
    """Close every sink (again: nothing for those closed already), raising the first failure.

    Args:
        sinks: the sinks.

    Raises:
        Exception: the first sink's ``close`` that failed, after all were tried.
    """
    failures = []
    for sink in sinks:
        try:
            sink.close()
        except Exception as err:  # the others are still closed, then the first is raised
            failures.append(err)
    if failures:
        raise failures[0]


def live_refiner(
    run, live: LiveConfig, source_rig: RigConfig | None, reference: str | os.PathLike | None
) -> SilhouetteRefiner:
    """The refinement step of a live session.

    Uses the run's cameras (intrinsics, crop boxes) at the poses of ``reference``
    (``voke-align save``) or, without one, the source rig's simulated poses.

    Raises:
        ValueError: the run has no rig, or a camera has no pose.
    """
    from voke.refine import reference_poses, rig_cameras, simulated_poses

    if run.rig is None:
        raise ValueError(f"{run.path}: the run has no rig.yaml, so no camera to refine with")
    poses = reference_poses(reference) if reference else simulated_poses(source_rig)
    cameras = rig_cameras(run.rig, run.cameras, poses)
    return SilhouetteRefiner(
        cameras, run.robot, None, live.refine_max_residual_px, live.refine_min_matched
    )


def format_report(report: dict) -> str:
    """The summary ``voke live`` prints at the end."""
    lat = report["latency_ms"]
    lines = [
        f"{report['estimates']} estimates in {report['elapsed_s']:.1f} s "
        f"({report['fps']:.1f} per second, back-end {report['backend']})",
        f"latency capture->estimate: median {lat['median']:.1f} ms, p90 {lat['p90']:.1f} ms, "
        f"max {lat['max']:.1f} ms; first tenth {lat['first_tenth_median']:.1f} ms, last tenth "
        f"{lat['last_tenth_median']:.1f} ms",
        f"frames: {report['captured']} captured, dropped {report['dropped']['preprocess']} "
        f"before preprocessing, {report['dropped']['inference']} before inference, "
        f"{report['source_dropped']} by the source's pairing",
        "stage medians: "
        + ", ".join(f"{k} {v:.2f} ms" for k, v in report["stage_ms"].items() if v == v),
    ]
    if report.get("backend_choice"):
        choice = report["backend_choice"]
        timed = ", ".join(f"{k} {v:.2f} ms" for k, v in choice["forward_ms"].items())
        lines.append(f"back-end auto picked {choice['picked']}: {timed or choice['note']}")
    for name, counts in report["sinks"].items():
        lines.append(f"sink {name}: {counts['sent']} sent, {counts['dropped']} dropped")
    if "tip_error_mm" in report:
        err = report["tip_error_mm"]
        lines.append(
            f"tip error vs ground truth: mean {err['mean']:.2f} mm, max {err['max']:.2f} mm"
        )
    if "raw_tip_error_mm" in report:
        err = report["raw_tip_error_mm"]
        lines.append(
            f"the network's own tip error (before refinement): mean {err['mean']:.2f} mm, max "
            f"{err['max']:.2f} mm"
        )
    if "refine" in report:
        fit = report["refine"]
        lines.append(
            f"refinement residual: median {fit['residual_px_median']:.2f} px, p90 "
            f"{fit['residual_px_p90']:.2f} px; {fit['doubtful']} estimates doubtful"
        )
    return "\n".join(lines)


#: A piped ``voke live`` prints a status line at least this often, seconds.
PIPED_STATUS_EVERY_S = 60.0
#: ... and sooner when the rate moved by more than this share since the last line.
PIPED_STATUS_RATE_CHANGE = 0.25


def status_changed(last: PipelineStats | None, now: PipelineStats) -> bool:
    """Whether a piped ``voke live`` prints a status line now, before the minute is up.

    It does for the first line, when frames were dropped (by a queue, the source or a sink)
    since the ``last`` line printed, when the pipeline stopped running, and when the rate moved
    by more than :data:`PIPED_STATUS_RATE_CHANGE` of the last line's.
    """
    if last is None or now.running != last.running:
        return True
    dropped = (now.dropped_total, sum(now.sink_dropped.values()))
    if dropped != (last.dropped_total, sum(last.sink_dropped.values())):
        return True
    return abs(now.fps - last.fps) > PIPED_STATUS_RATE_CHANGE * max(last.fps, 1e-9)


__all__ = [
    "PIPED_STATUS_EVERY_S",
    "LiveSession",
    "SummarySink",
    "close_all",
    "format_report",
    "live_refiner",
    "open_session",
    "status_changed",
]
