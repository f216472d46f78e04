"""Piecewise constant curvature (PCC) kinematics and fitting (Webster and Jones 2010).

A robot of n sections is described by per-section arrays of shape (n,):

- ``kappa``: curvature, 1/m (>= 0 in the canonical form),
- ``phi``: angle of the bending plane about the section's start z axis, radians,
- ``length``: arc length, metres.

Each section is twist-free: relative to its start frame, the frame at arc length ``l`` has
rotation ``Rz(phi) @ Ry(kappa * l) @ Rz(-phi)`` (a rotation by ``kappa * l`` about the axis
``(-sin phi, cos phi, 0)``) and position ``((1 - cos kl)/k cos phi, (1 - cos kl)/k sin phi,
sin(kl)/k)``. The formulas are written with ``sinc`` so that they are exact and smooth at
``kappa = 0``.

Internally the fits work in the wrap-free components ``(kx, ky) = (kappa cos phi, kappa sin phi)``,
in which the kinematics are smooth everywhere; networks regress the same components
(:func:`pcc_to_kxy`, :func:`pcc_from_kxy`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation


def pcc_to_kxy(kappa: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Wrap-free bending components (n, 2): ``(kappa cos phi, kappa sin phi)`` in 1/m."""
    kappa = np.asarray(kappa, dtype=float)
    phi = np.asarray(phi, dtype=float)
    return np.stack([kappa * np.cos(phi), kappa * np.sin(phi)], axis=-1)


def pcc_from_kxy(kxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pcc_to_kxy`: (kappa (n,) >= 0, phi (n,) in (-pi, pi])."""
    kxy = np.asarray(kxy, dtype=float)
    return np.hypot(kxy[..., 0], kxy[..., 1]), np.arctan2(kxy[..., 1], kxy[..., 0])


def arc_transforms(kx: np.ndarray, ky: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """Transforms (M, 4, 4) from the start to the end of arcs of length ``ell`` (M,), metres.

    The bending components kx, ky (M,) are in 1/m; all three broadcast against each other.
    """
    kx, ky, ell = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (kx, ky, ell)))
    kappa = np.hypot(kx, ky)
    theta = kappa * ell
    # (1 - cos kl) / k^2 = l^2 / 2 * sinc(kl / 2pi)^2 ; sin(kl) / k = l * sinc(kl / pi)
    radial = 0.5 * ell**2 * np.sinc(theta / (2 * np.pi)) ** 2
    T = np.zeros(kx.shape + (4, 4))
    T[..., :3, :3] = (
        Rotation.from_rotvec(
            np.stack([-ky * ell, kx * ell, np.zeros_like(ell)], axis=-1).reshape(-1, 3)
        )
        .as_matrix()
        .reshape(kx.shape + (3, 3))
    )
    T[..., 0, 3] = kx * radial
    T[..., 1, 3] = ky * radial
    T[..., 2, 3] = ell * np.sinc(theta / np.pi)
    T[..., 3, 3] = 1.0
    return T


def _chain(T_rel: np.ndarray) -> np.ndarray:
    """Cumulative products T_rel[0] @ T_rel[1] @ ... ; (n, 4, 4) -> (n, 4, 4)."""
    out = np.empty_like(T_rel)
    acc = np.eye(4)
    for i, T in enumerate(T_rel):
        acc = acc @ T
        out[i] = acc
    return out


def _check_sections(kappa, phi, length) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kappa, phi, length = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (kappa, phi, length))
    if not (kappa.shape == phi.shape == length.shape) or kappa.ndim != 1:
        raise ValueError(
            f"kappa, phi and length must be arrays of the same shape (n,), got "
            f"{kappa.shape}, {phi.shape}, {length.shape}"
        )
    if np.any(length <= 0):
        raise ValueError(f"section lengths must be > 0, got {length}")
    return kappa, phi, length


def _forward_kxy(kxy: np.ndarray, length: np.ndarray, s: np.ndarray | None) -> np.ndarray:
    kx, ky = kxy[:, 0], kxy[:, 1]
    T_ends = _chain(arc_transforms(kx, ky, length))
    if s is None:
        return T_ends
    s = np.atleast_1d(np.asarray(s, dtype=float))
    ends = np.cumsum(length)
    if np.any(s < -1e-12) or np.any(s > ends[-1] + 1e-9):
        raise ValueError(f"arc lengths s must lie in [0, {ends[-1]}] m, got {s.min()}..{s.max()}")
    section = np.minimum(np.searchsorted(ends, s, side="left"), len(length) - 1)
    starts = np.concatenate([[0.0], ends[:-1]])
    T_starts = np.concatenate([np.eye(4)[None], T_ends[:-1]])
    local = arc_transforms(kx[section], ky[section], np.clip(s - starts[section], 0, None))
    return T_starts[section] @ local


def pcc_forward(
    kappa: np.ndarray, phi: np.ndarray, length: np.ndarray, s: np.ndarray | None = None
) -> np.ndarray:
    """Forward kinematics of a PCC robot.

    Args:
        kappa: curvature per section (n,), 1/m.
        phi: bending-plane angle per section (n,), radians.
        length: arc length per section (n,), metres.
        s: optional arc-length positions from the base (M,), metres, in [0, sum(length)].

    Returns:
        Without ``s``: ``T_base_end`` of every section end, (n, 4, 4). With ``s``: the
        backbone frame at each position in ``s``, (M, 4, 4).
    """
    kappa, phi, length = _check_sections(kappa, phi, length)
    return _forward_kxy(pcc_to_kxy(kappa, phi), length, s)


def pcc_points(
    kappa: np.ndarray, phi: np.ndarray, length: np.ndarray, n_per_section: int
) -> np.ndarray:
    """Backbone points in the base frame, (1 + n * n_per_section, 3).

    The base, then ``n_per_section`` evenly spaced points per section, the last one at the section's
    end.
    """
    kappa, phi, length = _check_sections(kappa, phi, length)
    if n_per_section < 1:
        raise ValueError(f"n_per_section must be >= 1, got {n_per_section}")
    starts = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    fractions = np.arange(1, n_per_section + 1) / n_per_section
    s = np.concatenate([[0.0], (starts[:, None] + length[:, None] * fractions).ravel()])
    return pcc_forward(kappa, phi, length, s)[:, :3, 3]


# --------------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------------


def _closed_form_from_relative(
    T_rel: np.ndarray, length: float | None
) -> tuple[float, float, float]:
    """(kx, ky, length) of one section from its end frame relative to its start frame."""
    z_axis = T_rel[:3, 2]
    p = T_rel[:3, 3]
    theta = float(np.arccos(np.clip(z_axis[2], -1.0, 1.0)))
    chord = float(np.linalg.norm(p))
    if theta < 1e-9:
        phi = 0.0
        kappa = 0.0
        est_length = chord
    else:
        phi = float(np.arctan2(z_axis[1], z_axis[0]))
        if length is not None:
            kappa = theta / length
        else:
            kappa = 2.0 * np.sin(theta / 2.0) / max(chord, 1e-12)
        est_length = theta / kappa if kappa > 0 else chord
    return kappa * np.cos(phi), kappa * np.sin(phi), est_length if length is None else length


def fit_pcc_frames(
    T_base_ends: np.ndarray,
    lengths: np.ndarray | None = None,
    return_lengths: bool = False,
):
    """Fit PCC parameters to measured section-end frames (the paper's virtual mocap frames).

    A closed-form estimate per section (bending angle from the end frame's z axis, plane from
    its direction, curvature from the length or the chord) is refined by least squares over all
    sections together on the end positions and z axes. Twist about the backbone, which a PCC
    model cannot represent, is ignored.

    Args:
        T_base_ends: measured ``T_base_end`` of each section end, (n, 4, 4).
        lengths: known section lengths (n,), metres; when None they are fitted too.
        return_lengths: also return the (given or fitted) lengths.

    Returns:
        ``(kappa, phi)`` each (n,), or ``(kappa, phi, length)`` with ``return_lengths``.
    """
    T_base_ends = np.asarray(T_base_ends, dtype=float)
    if T_base_ends.ndim != 3 or T_base_ends.shape[1:] != (4, 4):
        raise ValueError(f"T_base_ends must have shape (n, 4, 4), got {T_base_ends.shape}")
    n = len(T_base_ends)
    fixed = lengths is not None
    if fixed:
        lengths = np.asarray(lengths, dtype=float).reshape(n)
    T_prev = np.eye(4)
    x0 = []
    for i in range(n):
        kx, ky, ell = _closed_form_from_relative(
            np.linalg.inv(T_prev) @ T_base_ends[i], lengths[i] if fixed else None
        )
        x0.append((kx, ky, ell))
        T_prev = T_base_ends[i]
    x0 = np.array(x0)
    scale = float(np.mean(x0[:, 2])) if not fixed else float(np.mean(lengths))
    target_p = T_base_ends[:, :3, 3]
    target_z = T_base_ends[:, :3, 2]

    def unpack(x):
        x = x.reshape(n, 2 if fixed else 3)
        return x[:, :2], (lengths if fixed else x[:, 2])

    def residual(x):
        kxy, ell = unpack(x)
        T = _forward_kxy(kxy, np.abs(ell) + 1e-12, None)
        return np.concatenate(
            [(T[:, :3, 3] - target_p).ravel(), scale * (T[:, :3, 2] - target_z).ravel()]
        )

    start = x0[:, :2].ravel() if fixed else x0.ravel()
    sol = least_squares(residual, start, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    kxy, ell = unpack(sol.x)
    kappa, phi = pcc_from_kxy(kxy)
    if return_lengths:
        return kappa, phi, np.abs(np.asarray(ell, dtype=float))
    return kappa, phi


def fit_pcc_points(
    points: np.ndarray,
    lengths: np.ndarray,
    variable_length: bool = False,
    s: np.ndarray | None = None,
):
    """Fit PCC parameters to backbone positions.

    Args:
        points: measured positions in the base frame, (M, 3), metres. By default the M = n
            section ends; with ``s``, points at those arc lengths.
        lengths: nominal section lengths (n,), metres (the initial guess when
            ``variable_length``).
        variable_length: also fit each section's length (soft arms extend under pressure).
        s: arc lengths of ``points`` (M,), metres; only with ``variable_length=False``.

    Returns:
        ``(kappa, phi)`` each (n,), or ``(kappa, phi, length)`` when ``variable_length``.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    lengths = np.asarray(lengths, dtype=float).ravel()
    n = len(lengths)
    if s is not None and variable_length:
        raise ValueError("fit_pcc_points: 's' cannot be combined with variable_length=True")
    if s is None and len(points) != n:
        raise ValueError(f"expected {n} section-end points, got {len(points)}")
    s_fit = None if s is None else np.asarray(s, dtype=float).ravel()

    # Closed-form start: the circle tangent to the start frame's z axis through each end point.
    x0 = []
    T_prev = np.eye(4)
    ends = np.cumsum(lengths)
    for i in range(n):
        if s is None:
            p_end = points[i]
        else:  # nearest measured point to this section's end
            p_end = points[int(np.argmin(np.abs(s_fit - ends[i])))]
        p = np.linalg.inv(T_prev)[:3] @ np.append(p_end, 1.0)
        r, z = float(np.hypot(p[0], p[1])), float(p[2])
        phi = float(np.arctan2(p[1], p[0])) if r > 1e-12 else 0.0
        kappa = 2 * r / (r * r + z * z) if r > 1e-12 else 0.0
        theta = 2 * np.arctan2(r, z)
        ell = theta / kappa if kappa > 0 else max(z, 1e-6)
        x0.append(
            (kappa * np.cos(phi), kappa * np.sin(phi), ell if variable_length else lengths[i])
        )
        T_prev = T_prev @ arc_transforms(x0[-1][0], x0[-1][1], x0[-1][2])
    x0 = np.array(x0)

    def unpack(x):
        x = x.reshape(n, 3 if variable_length else 2)
        return x[:, :2], (np.abs(x[:, 2]) + 1e-12 if variable_length else lengths)

    def residual(x):
        kxy, ell = unpack(x)
        T = _forward_kxy(kxy, ell, s_fit)
        return (T[:, :3, 3] - points).ravel()

    start = x0.ravel() if variable_length else x0[:, :2].ravel()
    method = "lm" if len(points) * 3 >= len(start) else "trf"
    sol = least_squares(residual, start, method=method, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    kxy, ell = unpack(sol.x)
    kappa, phi = pcc_from_kxy(kxy)
    if variable_length:
        return kappa, phi, np.asarray(ell, dtype=float)
    return kappa, phi
