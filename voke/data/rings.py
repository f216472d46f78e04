"""Virtual segment frames from rigid marker rings, and the per-frame PCC fit on them.

A rigid ring of markers (or a 6DOF body) sits at the base and at each section end. Each ring
becomes a frame per mocap sample: a least-squares rigid fit (scipy's ``Rotation.align_vectors``)
of the ring's layout to the markers seen in that sample. The layout (marker positions in the
ring's frame) is given in the marker config, or built from a reference sample, by default the
first one where every ring is complete:

- base ring: z is the normal of the ring's plane, pointing to the tip; x points from the ring's
  centroid to its first marker, in the plane. The origin is the ring's centroid
  (``base_origin: centroid``), or, by default (``base_origin: backbone``), the point of the
  ring's plane on the backbone: the foot of the perpendicular from the last ring's centroid in
  the reference sample (the robot is taken to be straight there). A fixed ``T_base_mocap``
  (mocap frame to the board's base frame) replaces the base ring.
- section-end rings: origin at the ring's centroid, orientation equal to the base frame's in the
  reference sample, so that the backbone's frame at each ring is aligned with the base frame
  when the robot is straight. A 6DOF body is aligned the same way.

``T_base_end`` of every section end then feeds :func:`voke.shapes.pcc.fit_pcc_frames`, one fit per
sample (section lengths fitted too unless fixed), and key points come from the frames: a key
point at a section end is that ring's measured origin, other key points lie on the fitted arcs at
the same fraction of their section.

A marker config (``--markers markers.yaml``)::

    name: segment-arm
    base: {markers: [base - 1, base - 2, base - 3, base - 4]}
    ends:                              # one per section, base to tip
      - {markers: [tip - 1, tip - 2, tip - 3, tip - 4]}
    # optional: layout_m per ring (marker positions in the ring frame, metres), body: NAME for a
    # 6DOF body, T_base_mocap (4 rows of 4), base_origin, reference_frame (0-based sample index)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from voke.config import NON_NEGATIVE, ConfigError, RobotConfig, load_config, within
from voke.data.mocap import MocapError, MocapRecording
from voke.geometry import invert_T, make_T
from voke.shapes.pcc import fit_pcc_frames, pcc_forward

#: Largest marker movement from the reference sample for a sample to count as "at rest" when
#: the layouts are averaged, metres.
STILL_M = 0.001


@dataclass(frozen=True)
class RingConfig:
    """One rigid ring of markers, or a 6DOF body, at the base or at a section end.

    Attributes:
        markers: the ring's marker labels (at least 3); empty when ``body`` is given.
        body: name of a 6DOF rigid body instead of markers.
        layout_m: marker positions in the ring's frame (one per marker), metres; None builds
            the layout from the reference sample.
    """

    markers: tuple[str, ...] = ()
    body: str = ""
    layout_m: tuple[tuple[float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        if bool(self.markers) == bool(self.body):
            raise ConfigError(f"a ring needs either markers or a body, got {self}")
        if self.markers and len(self.markers) < 3:
            raise ConfigError(f"a ring needs at least 3 markers, got {list(self.markers)}")
        if len(set(self.markers)) != len(self.markers):
            raise ConfigError(f"a ring lists a marker twice: {list(self.markers)}")
        if self.layout_m is not None and len(self.layout_m) != len(self.markers):
            raise ConfigError(
                f"layout_m needs one position per marker ({len(self.markers)}), got "
                f"{len(self.layout_m)}"
            )

    @property
    def label(self) -> str:
        return f"body {self.body!r}" if self.body else f"ring {list(self.markers)}"


@dataclass(frozen=True)
class MarkerConfig:
    """Which markers form which ring (the robot's mocap layout).

    Attributes:
        name: short name.
        ends: one ring per section end, base to tip.
        base: the base ring (defines the base frame unless ``T_base_mocap`` is given).
        T_base_mocap: fixed transform from the mocap frame to the base frame (4 rows of 4);
            takes precedence over the base ring.
        base_origin: where the base frame's origin lies (see the module docstring).
        reference_frame: 0-based sample index of the reference sample (robot straight), or None
            for the first sample where every ring is complete.
        reference_window_s: marker positions for the layouts are averaged over the samples
            from the reference sample to this much later where every marker is seen within
            1 mm of its reference position (the robot at rest), seconds; 0 uses the reference
            sample alone.
        min_markers: fewest visible markers of a ring for a frame (>= 3).
    """

    name: str
    ends: tuple[RingConfig, ...]
    base: RingConfig | None = None
    T_base_mocap: tuple[tuple[float, float, float, float], ...] | None = None
    base_origin: Literal["backbone", "centroid"] = "backbone"
    reference_frame: int | None = field(default=None, metadata=NON_NEGATIVE)
    reference_window_s: float = field(default=0.1, metadata=within(0, 60))
    min_markers: int = field(default=3, metadata=within(3, 1000))

    def __post_init__(self) -> None:
        if not self.ends:
            raise ConfigError(f"markers {self.name!r}: needs one ring per section end in 'ends'")
        if self.base is None and self.T_base_mocap is None:
            raise ConfigError(f"markers {self.name!r}: give a base ring or T_base_mocap")
        if self.T_base_mocap is not None:
            T = np.asarray(self.T_base_mocap, dtype=float)
            if T.shape != (4, 4):
                raise ConfigError(f"markers {self.name!r}: T_base_mocap must be 4 rows of 4")
            R = T[:3, :3]
            if not (np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
                raise ConfigError(f"markers {self.name!r}: T_base_mocap is not a rigid transform")
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise ConfigError(f"markers {self.name!r}: T_base_mocap's last row must be 0 0 0 1")
        if self.reference_window_s < 0:
            raise ConfigError(f"markers {self.name!r}: reference_window_s must be >= 0")
        if self.min_markers < 3:
            raise ConfigError(f"markers {self.name!r}: min_markers must be >= 3")

    @property
    def marker_names(self) -> tuple[str, ...]:
        """Every marker of every ring (base first)."""
        rings = ([self.base] if self.base is not None else []) + list(self.ends)
        return tuple(m for ring in rings for m in ring.markers)

    def check_robot(self, robot: RobotConfig, source: str = "the marker config") -> None:
        """Raise ConfigError unless there is one end ring per section of ``robot``."""
        if len(self.ends) != robot.n_sections:
            raise ConfigError(
                f"{source}: robot {robot.name!r} has {robot.n_sections} section(s), the marker "
                f"config {self.name!r} lists {len(self.ends)} end ring(s)"
            )


def load_markers(path: str | os.PathLike) -> MarkerConfig:
    """Load a marker config (strict YAML, see :class:`MarkerConfig`)."""
    return load_config(path, MarkerConfig)


# --------------------------------------------------------------------------------------------
# Rigid fits
# --------------------------------------------------------------------------------------------


def fit_rigid(
    layout: np.ndarray, observed: np.ndarray, min_markers: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transforms mapping a layout onto observed markers, per sample.

    Args:
        layout: (M, 3) marker positions in the ring frame, metres.
        observed: (F, M, 3) marker positions in the mocap frame, metres; NaN where missing.
        min_markers: fewest visible markers for a fit.

    Returns:
        ``T_mocap_ring`` (F, 4, 4) (NaN where fewer than ``min_markers`` are visible) and the RMS
        distance (F,) between the fitted layout and the visible markers, metres.
    """
    layout = np.asarray(layout, dtype=float)
    observed = np.asarray(observed, dtype=float)
    T = np.full((len(observed), 4, 4), np.nan)
    rms = np.full(len(observed), np.nan)
    visible = np.isfinite(observed).all(axis=2)
    for f in np.flatnonzero(visible.sum(axis=1) >= min_markers):
        v = visible[f]
        lo, ob = layout[v], observed[f, v]
        lc, oc = lo.mean(axis=0), ob.mean(axis=0)
        rot, _ = Rotation.align_vectors(ob - oc, lo - lc)
        R = rot.as_matrix()
        T[f] = make_T(R, oc - R @ lc)
        rms[f] = np.sqrt(np.mean(np.sum((lo @ R.T + T[f, :3, 3] - ob) ** 2, axis=1)))
    return T, rms


def plane_frame(points: np.ndarray, toward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame of a ring of markers.

    z is the plane's normal pointing to ``toward``, x points to the first marker.

    Args:
        points: (M, 3) marker positions, M >= 3, not collinear.
        toward: (3,) a point on the side the normal should point to.

    Returns:
        The rotation (3, 3) (columns x, y, z) and the centroid (3,).
    """
    points = np.asarray(points, dtype=float)
    centroid = points.mean(axis=0)
    _, sv, vt = np.linalg.svd(points - centroid)
    if sv[1] < 1e-3 * sv[0]:
        raise MocapError(f"the ring's markers are collinear (singular values {sv}); need a plane")
    z = vt[2] if vt[2] @ (np.asarray(toward) - centroid) >= 0 else -vt[2]
    x = points[0] - centroid
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z]), centroid


# --------------------------------------------------------------------------------------------
# The ring model and its frames
# --------------------------------------------------------------------------------------------


@dataclass
class RingFrames:
    """Virtual segment frames per sample.

    Attributes:
        time_s: (F,) sample times, mocap clock.
        T_mocap_base: (F, 4, 4); NaN where the base ring could not be fitted.
        T_base_ends: (F, n, 4, 4) section-end frames in the base frame; NaN where missing.
        base_rms_m: (F,) RMS of the base ring's rigid fit, metres (0 for a fixed transform).
        end_rms_m: (F, n) RMS of each end ring's rigid fit, metres (0 for bodies).
    """

    time_s: np.ndarray
    T_mocap_base: np.ndarray
    T_base_ends: np.ndarray
    base_rms_m: np.ndarray
    end_rms_m: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(F, n) end frames that could be built."""
        return np.isfinite(self.T_base_ends).all(axis=(2, 3))


@dataclass
class RingModel:
    """Layouts and alignments built once per recording, applied to any samples of it.

    Attributes:
        config: the marker config.
        reference_index: the reference sample (None when every ring has a given layout).
        base_layout: (M, 3) base markers in the base frame, or None (fixed transform or body).
        end_layouts: per end ring, (M, 3) markers in the end frame, or None for bodies.
        T_body_ends: per end ring, the fixed ``T_body_end`` (4, 4) of a 6DOF body, or None.
        source: the recording's file, for messages.
    """

    config: MarkerConfig
    reference_index: int | None
    base_layout: np.ndarray | None
    end_layouts: list[np.ndarray | None]
    T_body_ends: list[np.ndarray | None]
    source: str

    @classmethod
    def build(cls, rec: MocapRecording, config: MarkerConfig, wanted_by: str) -> RingModel:
        """Find the rings in ``rec`` and build their layouts (see the module docstring).

        Raises:
            MocapError: a marker or body of the config is not in the file, or no sample shows
                every ring completely when a reference sample is needed.
        """
        rings = ([config.base] if config.base is not None else []) + list(config.ends)
        for ring in rings:
            if ring.markers:
                rec.marker_indices(ring.markers, wanted_by)
            else:
                rec.body_index(ring.body, wanted_by)
        fixed_base = config.T_base_mocap is not None
        base = None if fixed_base else config.base
        needs_ref = [r for r in config.ends if r.layout_m is None] + (
            [base] if base is not None and base.layout_m is None and base.markers else []
        )
        ref = None
        if needs_ref:
            ref = config.reference_frame
            if ref is None:
                complete = np.ones(len(rec), dtype=bool)
                for ring in ([base] if base is not None else []) + list(config.ends):
                    complete &= _ring_complete(rec, ring, wanted_by)
                hits = np.flatnonzero(complete)
                if len(hits) == 0:
                    raise MocapError(
                        f"{rec.source}: no sample shows every marker of every ring, so the ring "
                        f"layouts cannot be built; give reference_frame or layout_m in {wanted_by}"
                    )
                ref = int(hits[0])
            elif not 0 <= ref < len(rec):
                raise MocapError(
                    f"{wanted_by}: reference_frame {ref} is outside the recording (0..{len(rec) - 1})"
                )
        ref_markers = _reference_markers(rec, config, ref) if ref is not None else None
        # The base frame in the reference sample.
        R_base_ref = None
        base_layout = None
        if fixed_base:
            R_base_ref = invert_T(np.asarray(config.T_base_mocap, dtype=float))[:3, :3]
        elif base.body:
            T_ref = rec.bodies_T[ref, rec.body_index(base.body)] if ref is not None else None
            R_base_ref = None if T_ref is None else T_ref[:3, :3]
        elif base.layout_m is not None:
            base_layout = np.asarray(base.layout_m, dtype=float)
            if ref is not None:
                obs = ref_markers[None, rec.marker_indices(base.markers)]
                R_base_ref = fit_rigid(base_layout, obs, config.min_markers)[0][0, :3, :3]
        else:
            pts = ref_markers[rec.marker_indices(base.markers)]
            tip = _ring_origin(rec, config.ends[-1], ref, ref_markers)
            R_base_ref, centroid = plane_frame(pts, tip)
            origin = centroid
            if config.base_origin == "backbone":
                z = R_base_ref[:, 2]
                origin = tip - ((tip - centroid) @ z) * z
            base_layout = (pts - origin) @ R_base_ref
        if ref is not None and (R_base_ref is None or not np.isfinite(R_base_ref).all()):
            raise MocapError(f"{rec.where(ref)}: the base is not visible in the reference sample")
        end_layouts: list[np.ndarray | None] = []
        T_body_ends: list[np.ndarray | None] = []
        for ring in config.ends:
            if ring.body:
                T_ref = rec.bodies_T[ref, rec.body_index(ring.body)]
                T_body_ends.append(invert_T(T_ref) @ make_T(R_base_ref, T_ref[:3, 3]))
                end_layouts.append(None)
            elif ring.layout_m is not None:
                end_layouts.append(np.asarray(ring.layout_m, dtype=float))
                T_body_ends.append(None)
            else:
                pts = ref_markers[rec.marker_indices(ring.markers)]
                end_layouts.append((pts - pts.mean(axis=0)) @ R_base_ref)
                T_body_ends.append(None)
        return cls(config, ref, base_layout, end_layouts, T_body_ends, rec.source)

    def frames(self, rec: MocapRecording) -> RingFrames:
        """The virtual frames of every sample of ``rec``.

        ``rec`` is the recording the model was built on, or a resampling of it.
        """
        cfg = self.config
        F = len(rec)
        if cfg.T_base_mocap is not None:
            T_mocap_base = np.broadcast_to(
                invert_T(np.asarray(cfg.T_base_mocap, dtype=float)), (F, 4, 4)
            ).copy()
            base_rms = np.zeros(F)
        elif cfg.base.body:
            T_mocap_base = rec.bodies_T[:, rec.body_index(cfg.base.body)].copy()
            base_rms = np.zeros(F)
        else:
            obs = rec.markers_m[:, rec.marker_indices(cfg.base.markers)]
            T_mocap_base, base_rms = fit_rigid(self.base_layout, obs, cfg.min_markers)
        T_base_mocap = np.full_like(T_mocap_base, np.nan)
        ok = np.isfinite(T_mocap_base).all(axis=(1, 2))
        T_base_mocap[ok] = invert_T(T_mocap_base[ok])
        n = len(cfg.ends)
        T_base_ends = np.full((F, n, 4, 4), np.nan)
        end_rms = np.full((F, n), np.nan)
        for i, ring in enumerate(cfg.ends):
            if ring.body:
                T_mocap_end = rec.bodies_T[:, rec.body_index(ring.body)] @ self.T_body_ends[i]
                end_rms[:, i] = np.where(np.isfinite(T_mocap_end[:, 0, 0]), 0.0, np.nan)
            else:
                obs = rec.markers_m[:, rec.marker_indices(ring.markers)]
                T_mocap_end, end_rms[:, i] = fit_rigid(self.end_layouts[i], obs, cfg.min_markers)
            T_base_ends[:, i] = T_base_mocap @ T_mocap_end
        return RingFrames(rec.time_s.copy(), T_mocap_base, T_base_ends, base_rms, end_rms)


def _ring_complete(rec: MocapRecording, ring: RingConfig, wanted_by: str) -> np.ndarray:
    if ring.body:
        return np.isfinite(rec.bodies_T[:, rec.body_index(ring.body, wanted_by)]).all(axis=(1, 2))
    idx = rec.marker_indices(ring.markers, wanted_by)
    return np.isfinite(rec.markers_m[:, idx]).all(axis=(1, 2))


def _reference_markers(rec: MocapRecording, config: MarkerConfig, ref: int) -> np.ndarray:
    """(M, 3) every marker averaged over the still samples from ``ref`` on.

    Averaged over the samples from ``ref`` to ``reference_window_s`` later in which all the config's
    markers are seen within ``STILL_M`` of where they are in ``ref`` (the robot at rest; always
    including ``ref`` itself).
    """
    idx = rec.marker_indices(config.marker_names)
    window = rec.time_s <= rec.time_s[ref] + config.reference_window_s
    window &= np.arange(len(rec)) >= ref
    moved = np.linalg.norm(rec.markers_m[:, idx] - rec.markers_m[ref, idx], axis=2)
    window &= np.all(moved <= STILL_M, axis=1)  # False where a marker is missing (NaN)
    window[ref] = True
    return rec.markers_m[window].mean(axis=0)


def _ring_origin(
    rec: MocapRecording, ring: RingConfig, index: int, markers: np.ndarray
) -> np.ndarray:
    """Centroid of a marker ring (``markers`` (M, 3)) or a body's origin in sample ``index``."""
    if ring.body:
        return rec.bodies_T[index, rec.body_index(ring.body), :3, 3]
    return markers[rec.marker_indices(ring.markers)].mean(axis=0)


# --------------------------------------------------------------------------------------------
# PCC fit and key points per sample
# --------------------------------------------------------------------------------------------


@dataclass
class SectionFit:
    """Per-sample PCC fit on the virtual frames.

    Attributes:
        kappa, phi, length: (F, n) curvature (1/m), bending plane (rad), arc length (m); NaN
            where some end frame is missing.
        keypoints: (F, K, 3) key points in the base frame, metres; NaN where unknown.
        end_error_m: (F, n) distance between each fitted section end and its measured ring
            origin, metres (the fit residual).
        angle_error_rad: (F, n) angle between the fitted and the measured end tangents, radians.
    """

    kappa: np.ndarray
    phi: np.ndarray
    length: np.ndarray
    keypoints: np.ndarray
    end_error_m: np.ndarray
    angle_error_rad: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(F,) samples with a PCC fit."""
        return np.isfinite(self.kappa).all(axis=1)

    @property
    def pcc(self) -> np.ndarray:
        """(F, n, 3) kappa, phi, length per section."""
        return np.stack([self.kappa, self.phi, self.length], axis=-1)


def fit_sections(
    frames: RingFrames, robot: RobotConfig, fixed_length: bool = False, progress: bool = False
) -> SectionFit:
    """Fit one PCC robot per sample to the section-end frames, and place the key points.

    Args:
        frames: the virtual frames.
        robot: section lengths (fixed, or the nominal lengths key points are placed by) and key
            points.
        fixed_length: keep the robot's section lengths instead of fitting them.
        progress: show a progress bar.
    """
    from voke.progress import progress_bar

    F, n = frames.T_base_ends.shape[:2]
    if n != robot.n_sections:
        raise ValueError(f"expected {robot.n_sections} section-end frames, got {n}")
    nominal = np.asarray(robot.sections_m, dtype=float)
    ends_nominal = np.cumsum(nominal)
    s_kp = np.asarray(robot.keypoint_s_m, dtype=float)
    section = np.minimum(np.searchsorted(ends_nominal - 1e-9, s_kp, side="left"), n - 1)
    at_end = np.abs(s_kp - ends_nominal[section]) < 1e-9
    kappa, phi, length = (np.full((F, n), np.nan) for _ in range(3))
    end_err, ang_err = np.full((F, n), np.nan), np.full((F, n), np.nan)
    keypoints = np.full((F, len(s_kp), 3), np.nan)
    valid = frames.valid
    for k in np.flatnonzero(at_end):
        ok = valid[:, section[k]]
        keypoints[ok, k] = frames.T_base_ends[ok, section[k], :3, 3]
    rows = np.flatnonzero(valid.all(axis=1))
    for f in progress_bar(rows, desc="PCC fit", unit="frame", disable=not progress):
        T_meas = frames.T_base_ends[f]
        k_f, p_f, l_f = fit_pcc_frames(
            T_meas, lengths=nominal if fixed_length else None, return_lengths=True
        )
        kappa[f], phi[f], length[f] = k_f, p_f, l_f
        T_fit = pcc_forward(k_f, p_f, l_f)
        end_err[f] = np.linalg.norm(T_fit[:, :3, 3] - T_meas[:, :3, 3], axis=1)
        cos = np.clip(np.sum(T_fit[:, :3, 2] * T_meas[:, :3, 2], axis=1), -1.0, 1.0)
        ang_err[f] = np.arccos(cos)
        inner = ~at_end
        if inner.any():
            starts_fit = np.concatenate([[0.0], np.cumsum(l_f)[:-1]])
            starts_nom = ends_nominal - nominal
            sec = section[inner]
            s_fit = starts_fit[sec] + (s_kp[inner] - starts_nom[sec]) * l_f[sec] / nominal[sec]
            keypoints[f, inner] = pcc_forward(k_f, p_f, l_f, s=s_fit)[:, :3, 3]
    return SectionFit(kappa, phi, length, keypoints, end_err, ang_err)
