"""The realign view's control panel: per-camera status, guidance, images, and the buttons.

:class:`RealignPanel` builds the GUI elements once and :meth:`RealignPanel.show` updates them
from the monitor's :class:`~voke_align.monitor.CameraStatus` es. The elements are shared by
every browser tab (viser's server-wide GUI), so all tabs show the same state.

Texts the browser tests look for: each camera's status line is ``"<camera>: <state>"`` in bold
after an icon (for example ``cam0: not aligned``); the buttons are ``Save reference``, ``Reload
reference`` and ``Start live estimation``; while the model is not ready, the note under the
start button begins with ``Waiting:`` and says why (for example ``Waiting: the demo model is
training: epoch 5 of about 13, 2 min left.``); the simulated cameras' practice controls are
button groups labelled ``Move <camera>`` and ``Turn <camera>``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import viser

from voke_align.app.overlay import draw_tag_overlay
from voke_align.monitor import CameraStatus

#: Image width in the panel, pixels.
PANEL_IMAGE_WIDTH = 400

#: Nudge buttons: label -> (axis index 0..2, sign); translations along the camera's right,
#: down, forward axes; rotations about them (pan about down, tilt about right, roll about
#: forward), named as voke_align.compare's guidance names them.
MOVE_OPTIONS = {
    "left": (0, -1.0),
    "right": (0, 1.0),
    "up": (1, -1.0),
    "down": (1, 1.0),
    "forward": (2, 1.0),
    "back": (2, -1.0),
}
TURN_OPTIONS = {
    "pan left": (1, -1.0),
    "pan right": (1, 1.0),
    "tilt up": (0, 1.0),
    "tilt down": (0, -1.0),
    "roll ccw": (2, -1.0),
    "roll cw": (2, 1.0),
}


def nudge_motion(option: str, step_mm: float, step_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The camera-frame motion of a nudge button.

    Translation (3,) metres, rotation vector (3,) radians.

    Raises:
        ValueError: an unknown option.
    """
    translation, rotvec = np.zeros(3), np.zeros(3)
    if option in MOVE_OPTIONS:
        axis, sign = MOVE_OPTIONS[option]
        translation[axis] = sign * step_mm / 1000
    elif option in TURN_OPTIONS:
        axis, sign = TURN_OPTIONS[option]
        rotvec[axis] = sign * math.radians(step_deg)
    else:
        raise ValueError(
            f"unknown nudge {option!r}; expected one of {[*MOVE_OPTIONS, *TURN_OPTIONS]}"
        )
    return translation, rotvec


_STATE_TEXT = {
    "waiting": "waiting for frames",
    "dropped": "dropped (no frames)",
    "no tags": "no board tags seen",
    "measured": "measured (no reference to compare with)",
    "aligned": "aligned",
    "not aligned": "not aligned",
}


#: Marks before the status line (characters that DejaVu Sans, Debian's default font, has).
_STATE_ICON = {
    "waiting": "…",
    "dropped": "⚠",
    "no tags": "⚠",
    "measured": "•",
    "aligned": "✓",
    "not aligned": "✗",
}


def status_line(status: CameraStatus) -> str:
    """``cam0: not aligned``: the camera's name and state in words."""
    return f"{status.name}: {_STATE_TEXT[status.state]}"


def details_markdown(status: CameraStatus) -> str:
    """The numbers under a camera's image: offset, pixel shift, RMS, tags used, warnings."""
    lines = []
    if status.delta is not None:
        d = status.delta
        lines += [
            f"- offset {d.offset_text(axes=True)}",
            f"- pixel shift {d.pixel_shift_px:.2f} px",
        ]
    if status.measurement is not None:
        tags = ", ".join(str(t) for t in status.measurement.tag_ids)
        lines += [
            f"- reprojection error {status.measurement.rms_px:.3f} px",
            f"- tags used: {tags}",
        ]
    lines += [f"- {note}" for note in status.notes]
    if status.message:
        lines.append(f"- {status.message}")
    return "\n".join(lines) if lines else "-"


def guidance_markdown(status: CameraStatus) -> str:
    """The guidance sentences as a numbered list (or why there is none)."""
    if status.guidance:
        return "\n".join(f"{i + 1}. {s}" for i, s in enumerate(status.guidance))
    if status.state == "measured":
        return "No reference saved yet: press **Save reference** to keep these poses."
    return "No guidance without a board pose."


@dataclass
class _CameraWidgets:
    folder: viser.GuiFolderHandle
    status: viser.GuiMarkdownHandle
    image: viser.GuiImageHandle
    guidance: viser.GuiMarkdownHandle
    details: viser.GuiMarkdownHandle


class RealignPanel:
    """The realign view's GUI elements.

    Args:
        gui: the server's GUI API (``server.gui``).
        camera_names: the cameras, in rig order.
        image_sizes: ``{camera: (width, height)}`` of the camera images.
        on_save: called with the clicking client when the operator confirms saving.
        on_reload: called with the clicking client for "Reload reference".
        on_start_live: called with the clicking client for "Start live estimation".
        on_nudge: ``(camera, translation_cam_m (3,), rotvec_cam_rad (3,))`` for the practice
            controls, or None (real cameras: no practice controls).
        on_reset_camera: ``(camera)``: put a simulated camera back at its rig pose, or None.
        reference_text: what the reference line says (file and state).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        camera_names: Sequence[str],
        image_sizes: Mapping[str, tuple[int, int]],
        *,
        on_save: Callable[[viser.ClientHandle | None], None],
        on_reload: Callable[[viser.ClientHandle | None], None],
        on_start_live: Callable[[viser.ClientHandle | None], None],
        on_nudge: Callable[[str, np.ndarray, np.ndarray], None] | None = None,
        on_reset_camera: Callable[[str], None] | None = None,
        reference_text: str = "",
    ) -> None:
        self.gui = gui
        self.camera_names = tuple(camera_names)
        self._on_save = on_save
        self.folder = gui.add_folder("Realign cameras")
        with self.folder:
            self.preparation = gui.add_markdown("", visible=False)
            self.preparation_bar = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.summary = gui.add_markdown("Waiting for the cameras ...")
            self.reference = gui.add_markdown(reference_text)
            with gui.add_folder("Reference and hand-over"):
                self.save_button = gui.add_button("Save reference", icon=viser.Icon.DEVICE_FLOPPY)
                self.reload_button = gui.add_button("Reload reference", icon=viser.Icon.REFRESH)
                self.override = gui.add_checkbox(
                    "Start although not aligned",
                    False,
                    hint="The network was trained with the saved camera poses: with a camera "
                    "off its pose, its estimates are off too.",
                )
                self.start_button = gui.add_button(
                    "Start live estimation", icon=viser.Icon.PLAYER_PLAY, disabled=True
                )
                self.start_note = gui.add_markdown("")
            if on_nudge is not None:
                with gui.add_folder("Practice (simulated cameras)", expand_by_default=True):
                    gui.add_markdown(
                        "Move a simulated camera away, then follow its guidance back to aligned."
                    )
                    self.step_mm = gui.add_slider(
                        "Step (mm)", min=0.1, max=10.0, step=0.1, initial_value=2.0
                    )
                    self.step_deg = gui.add_slider(
                        "Step (deg)", min=0.02, max=2.0, step=0.02, initial_value=0.2
                    )
            self.cameras: dict[str, _CameraWidgets] = {}
            for name in self.camera_names:
                w, h = image_sizes[name]
                width, height = PANEL_IMAGE_WIDTH, round(PANEL_IMAGE_WIDTH * h / w)
                folder = gui.add_folder(f"Camera {name}")
                with folder:
                    status = gui.add_markdown(f"**{name}: {_STATE_TEXT['waiting']}**")
                    guidance = gui.add_markdown("")
                    image = gui.add_image(
                        np.zeros((height, width, 3), np.uint8),
                        label=f"{name}: saved (blue) and current (orange) tag corners",
                        format="jpeg",
                        jpeg_quality=75,
                    )
                    details = gui.add_markdown("")
                    if on_nudge is not None:
                        self._add_nudges(name, on_nudge, on_reset_camera)
                self.cameras[name] = _CameraWidgets(folder, status, image, guidance, details)
        self.save_button.on_click(lambda event: self._confirm_save(event.client))
        self.reload_button.on_click(lambda event: on_reload(event.client))
        self.start_button.on_click(lambda event: on_start_live(event.client))
        self._all_aligned = False
        self._model_wait: str | None = None
        self.override.on_update(lambda _: self._update_start())

    def _add_nudges(self, name, on_nudge, on_reset_camera) -> None:
        move = self.gui.add_button_group(f"Move {name}", tuple(MOVE_OPTIONS))
        turn = self.gui.add_button_group(f"Turn {name}", tuple(TURN_OPTIONS))

        def nudge(event) -> None:
            translation, rotvec = nudge_motion(
                event.target.value, self.step_mm.value, self.step_deg.value
            )
            on_nudge(name, translation, rotvec)

        move.on_click(nudge)
        turn.on_click(nudge)
        if on_reset_camera is not None:
            reset = self.gui.add_button(f"Put {name} back on its rig pose")
            reset.on_click(lambda _: on_reset_camera(name))

    def _confirm_save(self, client: viser.ClientHandle | None) -> None:
        """Ask the clicking tab for confirmation before saving."""
        if client is None:  # no browser (called from code): save directly
            self._on_save(None)
            return
        with client.gui.add_modal("Save the current camera poses as the reference?") as modal:
            client.gui.add_markdown(self.reference.content)
            client.gui.add_markdown(
                "The current file is kept as a timestamped backup beside it; the network "
                "stays valid only for the poses it was trained with."
            )
            confirm = client.gui.add_button("Save", color="blue")
            cancel = client.gui.add_button("Cancel", color="gray")

        def do_save(event) -> None:
            modal.close()
            self._on_save(event.client)

        confirm.on_click(do_save)
        cancel.on_click(lambda _: modal.close())

    def set_model_wait(self, reason: str | None) -> None:
        """Keep "Start live estimation" disabled, saying why (None: the model is ready)."""
        if reason != self._model_wait:
            self._model_wait = reason
            self._update_start()

    def show_preparation(self, markdown: str | None, percent: float | None = None) -> None:
        """Show how the model's preparation stands, with a progress bar when ``percent`` is known.

        ``percent`` runs from 0 to 100; None hides both.
        """
        self.preparation.visible = markdown is not None
        if markdown is not None:
            _set(self.preparation, markdown)
        self.preparation_bar.visible = percent is not None
        if percent is not None and self.preparation_bar.value != round(percent, 1):
            self.preparation_bar.value = round(percent, 1)

    def _update_start(self) -> None:
        allowed = self._model_wait is None and (self._all_aligned or self.override.value)
        self.start_button.disabled = not allowed
        if self._model_wait is not None:
            note = f"**Waiting:** {self._model_wait}."
        elif self._all_aligned:
            note = "Every camera is aligned: the network's training poses hold."
        elif self.override.value:
            note = (
                "⚠ **Not every camera is aligned.** Estimates will be off by however much the "
                "cameras moved."
            )
        else:
            note = "Enabled once every camera is aligned (or tick the override)."
        if self.start_note.content != note:
            self.start_note.content = note

    def set_reference_text(self, text: str) -> None:
        self.reference.content = text

    @property
    def visible(self) -> bool:
        return self.folder.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.folder.visible = value

    def show(self, statuses: Mapping[str, CameraStatus], images: bool = True) -> None:
        """Update every camera's widgets from its latest status.

        Args:
            statuses: ``{camera: CameraStatus}``.
            images: also re-encode and send the images (the caller limits their rate).
        """
        for name, status in statuses.items():
            widgets = self.cameras[name]
            _set(widgets.status, f"{_STATE_ICON[status.state]} **{status_line(status)}**")
            _set(widgets.guidance, guidance_markdown(status))
            _set(widgets.details, details_markdown(status))
            if images and status.image is not None:
                widgets.image.image = draw_tag_overlay(
                    status.image,
                    status.detected_px,
                    status.saved_px,
                    max_width=PANEL_IMAGE_WIDTH,
                    aligned=status.aligned,
                )
        states = [statuses[c].state for c in self.camera_names if c in statuses]
        aligned = sum(s == "aligned" for s in states)
        self._all_aligned = bool(states) and aligned == len(states)
        summary = (
            "**All cameras aligned.**"
            if self._all_aligned
            else f"**{aligned} of {len(states)} cameras aligned.**"
        )
        _set(self.summary, summary)
        self._update_start()

    @property
    def all_aligned(self) -> bool:
        """Every camera was aligned at the last :meth:`show`."""
        return self._all_aligned


def _set(handle: viser.GuiMarkdownHandle, content: str) -> None:
    """Send markdown only when it changed (each assignment is a message to every tab)."""
    if handle.content != content:
        handle.content = content
