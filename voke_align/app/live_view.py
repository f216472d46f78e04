"""The live view: estimated key points in 3D, camera images with masks, rates, tip plots, drift.

For refined estimates (``voke-align serve --refine silhouette``) also the fit's residual and, on a
toggle, the network's raw estimate beside the refined one.

:class:`LivePanel` holds the live view's GUI elements; :class:`ViserViewSink` is the live
pipeline's sink (:class:`voke.live.pipeline.Pipeline` calls ``send(estimate)`` from its own sink
thread) that draws each estimate in the scene and the panel, at most ``max_rate_hz`` times a
second (viser merges updates into 1/60 s windows anyway) and the images at ``image_rate_hz``.

Texts the browser tests look for: the rates line ``<fps> fps`` and the button ``Back to
realign``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import viser

from voke.config import RobotConfig
from voke.shapes.pcc import pcc_points
from voke_align.app.overlay import image_with_mask
from voke_align.app.scene import RigScene
from voke_align.app.scene import _show_points as show_points
from voke_align.monitor import CameraStatus

#: Image width in the panel, pixels (image and mask side by side).
PANEL_IMAGE_WIDTH = 400
#: Seconds of tip position the scrolling plot shows.
TIP_PLOT_S = 10.0
#: Points per PCC section drawn for the backbone curve.
CURVE_POINTS_PER_SECTION = 12
#: Colour of the network's raw estimate when a refined one is drawn (orange).
RAW_ESTIMATE_RGB = (255, 140, 0)


def backbone_curve(robot: RobotConfig, keypoints: np.ndarray, pcc: np.ndarray | None) -> np.ndarray:
    """Points (M, 3) of the backbone to draw.

    The sampled PCC curve when ``pcc`` is given ((n, 2) kappa, phi or (n, 3) with the section
    lengths), else the base origin followed by the key points (viser draws a smooth spline through
    them).
    """
    if pcc is not None:
        pcc = np.asarray(pcc, dtype=float)
        lengths = pcc[:, 2] if pcc.shape[1] == 3 else np.asarray(robot.sections_m)
        return pcc_points(pcc[:, 0], pcc[:, 1], lengths, CURVE_POINTS_PER_SECTION)
    return np.vstack([np.zeros((1, 3)), np.asarray(keypoints, dtype=float)])


def rates_markdown(fps: float, latency_ms: float, latency_p90_ms: float, dropped: int) -> str:
    """The live view's rates line: frames per second, capture-to-estimate latency, drops."""
    latency = "-" if math.isnan(latency_ms) else f"{latency_ms:.0f} ms (p90 {latency_p90_ms:.0f})"
    return f"**{fps:.1f} fps** · capture-to-estimate latency {latency} · dropped frames {dropped}"


def refinement_markdown(estimate, camera_names: Sequence[str]) -> str:
    """The live view's refinement line; empty for an estimate that was not refined.

    Each camera's fit residual and matched share, and a warning when the estimate is doubtful.
    """
    fit = estimate.refinement
    if fit is None:
        return ""
    cameras = " · ".join(
        f"{name} {residual:.2f} px ({matched:.0%} of the outline matched)"
        for name, residual, matched in zip(camera_names, fit.residual_px, fit.matched_fraction)
    )
    line = f"Refined on the masks: residual {cameras}."
    if estimate.doubtful:
        line = "⚠ **Doubtful estimate**: the robot's outline does not fit the masks. " + line
    return line


def novelty_markdown(estimate) -> str:
    """The live view's novelty line; empty for a run without training poses.

    The estimate's distance from the nearest training pose, and a warning when the run's
    novelty flag is set (:mod:`voke.training.novelty`: its tip error is likely above 3 % of the
    length).
    """
    if getattr(estimate, "novelty_mm", None) is None:
        return ""
    line = f"Distance to the nearest training pose: {estimate.novelty_mm:.1f} mm."
    if estimate.novel:
        line = (
            "⚠ **Novel pose**: the estimate is likely off by more than 3 % of the length (a "
            "pose unlike those trained on, or a fit that ran off); record such poses and train "
            "again. " + line
        )
    return line


def drift_markdown(statuses: Mapping[str, CameraStatus]) -> str:
    """The live view's camera check: a warning for every camera that left its saved pose."""
    drifted = [s for s in statuses.values() if s.state in ("not aligned", "no tags", "dropped")]
    if not statuses or all(s.state == "waiting" for s in statuses.values()):
        return "Camera check: waiting for the first check."
    if all(s.state == "measured" for s in statuses.values()):
        return "Camera check: no reference saved, drift cannot be checked."
    if not drifted:
        return "Camera check: every camera is on its saved pose."
    lines = []
    for s in drifted:
        if s.delta is not None:
            lines.append(
                f"⚠ **{s.name} has drifted**: {s.delta.offset_text()} from its saved pose."
            )
        else:
            lines.append(f"⚠ **{s.name}**: {s.state} ({s.message})")
    lines.append("Estimates are off while a camera is off its pose: go back to realign.")
    return "\n\n".join(lines)


class LivePanel:
    """The live view's GUI elements.

    Args:
        gui: the server's GUI API.
        camera_names: the cameras, in the run's order.
        on_back: called with the clicking client for "Back to realign".
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        camera_names: Sequence[str],
        on_back: Callable[[viser.ClientHandle | None], None],
    ) -> None:
        self.folder = gui.add_folder("Live estimation", visible=False)
        with self.folder:
            self.title = gui.add_markdown("Estimated key points (red) and ground truth (green).")
            self.rates = gui.add_markdown(rates_markdown(0.0, math.nan, math.nan, 0))
            self.error = gui.add_markdown("")
            self.refinement = gui.add_markdown("")
            self.show_raw = gui.add_checkbox(
                "Show the network's raw estimate (orange)", initial_value=False, visible=False
            )
            self.drift = gui.add_markdown(drift_markdown({}))
            self.back_button = gui.add_button("Back to realign", icon=viser.Icon.ARROW_BACK_UP)
            empty = np.zeros(2)
            self.tip_plot = gui.add_uplot(
                data=(empty, empty, empty, empty),
                series=(
                    {"label": "t (s)"},
                    {"label": "tip x (mm)", "stroke": "#d62728"},
                    {"label": "tip y (mm)", "stroke": "#2ca02c"},
                    {"label": "tip z (mm)", "stroke": "#1f77b4"},
                ),
                title="Tip position",
                scales={"x": {"time": False}},
                aspect=2.0,
            )
            self.error_plot = gui.add_uplot(
                data=(empty, empty),
                series=(
                    {"label": "t (s)"},
                    {"label": "tip error (mm)", "stroke": "#9467bd"},
                ),
                title="Tip error against the ground truth",
                scales={"x": {"time": False}},
                aspect=2.0,
                visible=False,  # shown once the source delivers ground truth
            )
            self.images = {
                name: gui.add_image(
                    np.zeros((PANEL_IMAGE_WIDTH // 2, PANEL_IMAGE_WIDTH, 3), np.uint8),
                    label=f"{name}: image and mask",
                    format="jpeg",
                    jpeg_quality=75,
                )
                for name in camera_names
            }
        self.back_button.on_click(lambda event: on_back(event.client))

    @property
    def visible(self) -> bool:
        return self.folder.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.folder.visible = value

    def set_title(self, text: str) -> None:
        if self.title.content != text:
            self.title.content = text

    def show_rates(
        self, fps: float, latency_ms: float, latency_p90_ms: float, dropped: int
    ) -> None:
        self.rates.content = rates_markdown(fps, latency_ms, latency_p90_ms, dropped)

    def show_drift(self, statuses: Mapping[str, CameraStatus]) -> None:
        text = drift_markdown(statuses)
        if self.drift.content != text:
            self.drift.content = text


class ViserViewSink:
    """The pipeline sink that draws estimates in the web app (scene and live panel).

    Args:
        scene: the app's scene (key points and curves).
        panel: the live panel (images, tip plot, error line).
        robot: the robot (section lengths for PCC curves, which key point is the tip).
        camera_names: the cameras whose images are shown, in the run's order.
        max_rate_hz: scene updates per second at most.
        image_rate_hz: image updates per second at most.
    """

    name = "viser"

    def __init__(
        self,
        scene: RigScene,
        panel: LivePanel,
        robot: RobotConfig,
        camera_names: Sequence[str],
        *,
        max_rate_hz: float = 30.0,
        image_rate_hz: float = 10.0,
    ) -> None:
        self.scene = scene
        self.panel = panel
        self.robot = robot
        self.camera_names = tuple(camera_names)
        self.min_period_s = 1.0 / max_rate_hz
        self.image_period_s = 1.0 / image_rate_hz
        self._lock = threading.Lock()
        self._tip = deque()  # (t_capture_s, tip (3,), truth tip (3,) or NaN)
        self._last_draw = self._last_image = self._last_plot = -math.inf
        self.latest = None
        self.received = 0
        self.drawn = 0
        self.raw_points = scene.scene.add_point_cloud(
            "/live/raw/points",
            np.zeros((0, 3)),
            colors=RAW_ESTIMATE_RGB,
            point_size=0.010,
            point_shape="circle",
            precision="float32",
            visible=False,
        )
        self.raw_curve = scene.scene.add_spline_catmull_rom(
            "/live/raw/curve",
            points=np.zeros((2, 3)),
            thickness=0.003,
            color=RAW_ESTIMATE_RGB,
            visible=False,
        )

    def send(self, estimate) -> None:
        """Record one :class:`voke.live.pipeline.Estimate` and draw it when it is time."""
        truth = None if estimate.truth is None else estimate.truth.keypoints
        with self._lock:
            self.latest = estimate
            self.received += 1
            tip_truth = np.full(3, np.nan) if truth is None else np.asarray(truth[-1], float)
            self._tip.append((estimate.t_capture_s, np.asarray(estimate.keypoints[-1]), tip_truth))
            while self._tip and self._tip[-1][0] - self._tip[0][0] > TIP_PLOT_S:
                self._tip.popleft()
        now = time.monotonic()
        if now - self._last_draw < self.min_period_s:
            return
        self._last_draw = now
        self.draw(estimate)
        if now - self._last_plot >= 0.2:
            self._last_plot = now
            self._draw_plot()
        if estimate.images is not None and now - self._last_image >= self.image_period_s:
            self._last_image = now
            self._draw_images(estimate)

    def draw(self, estimate) -> None:
        """Put an estimate's key points (and the ground truth, if known) into the scene."""
        self.scene.set_estimate(
            estimate.keypoints, backbone_curve(self.robot, estimate.keypoints, estimate.pcc)
        )
        truth = estimate.truth
        if truth is not None and truth.keypoints is not None:
            self.scene.set_truth(
                truth.keypoints, backbone_curve(self.robot, truth.keypoints, truth.pcc)
            )
        else:
            self.scene.set_truth(None, None)
        refined = estimate.raw_keypoints is not None
        self.panel.show_raw.visible = refined
        raw = estimate.raw_keypoints if refined and self.panel.show_raw.value else None
        show_points(
            self.raw_points,
            self.raw_curve,
            raw,
            None if raw is None else backbone_curve(self.robot, raw, None),
        )
        text = refinement_markdown(estimate, self.camera_names)
        text = "\n\n".join(t for t in (novelty_markdown(estimate), text) if t)
        if self.panel.refinement.content != text:
            self.panel.refinement.content = text
        self.drawn += 1

    def _draw_plot(self) -> None:
        with self._lock:
            rows = list(self._tip)
        if len(rows) < 2:
            return
        t = np.array([r[0] for r in rows])
        tips = np.array([r[1] for r in rows]) * 1000
        self.panel.tip_plot.data = (t - t[-1], tips[:, 0], tips[:, 1], tips[:, 2])
        truth = np.array([r[2] for r in rows]) * 1000
        errors = np.linalg.norm(tips - truth, axis=1)
        known = np.isfinite(errors)
        if known.sum() >= 2:
            self.panel.error_plot.data = (t[known] - t[-1], errors[known])
            self.panel.error_plot.visible = True
        errors = errors[known]
        text = (
            f"Tip error against the ground truth: mean {errors.mean():.1f} mm, max "
            f"{errors.max():.1f} mm over the last {t[-1] - t[0]:.0f} s."
            if len(errors)
            else ""
        )
        if self.panel.error.content != text:
            self.panel.error.content = text

    def _draw_images(self, estimate) -> None:
        for i, name in enumerate(self.camera_names):
            image = estimate.images.get(name)
            if image is None:
                continue
            mask = None if estimate.masks is None else estimate.masks[i]
            self.panel.images[name].image = image_with_mask(image, mask, PANEL_IMAGE_WIDTH)

    def close(self) -> None:
        """Hide the raw estimate (the rest of the scene belongs to the app)."""
        show_points(self.raw_points, self.raw_curve, None, None)
