"""How well a recording covers the robot's poses: nearest training poses, novelty, workspace.

A network trained on a recording behaves, far from its training poses, like a lookup of the
poses it was trained on. These pure functions measure that:

- :func:`nearest_poses` finds, for each query pose, the nearest training pose (all key points
  stacked into one vector, a :class:`scipy.spatial.cKDTree`) and its distance at the tip and
  averaged over the key points;
- :func:`lookup_predictions` is the baseline that returns that nearest training pose (what a
  network that only memorised its training frames could do at best, knowing the true pose);
- :func:`mask_thumbnails` and :class:`MaskIndex` measure how unlike the training frames' masks
  a frame's masks are (the novelty of the network's input);
- :func:`novelty_threshold` finds where the error starts to grow with a novelty score, and
  :func:`separating_threshold` the value that best separates large errors from small ones
  (the live novelty flag's thresholds, :mod:`voke.training.novelty`);
- :func:`workspace_fill`, :func:`section_spread` and :func:`block_distances` summarise a
  recording (``voke dataset coverage``).

Poses are key points (N, K, 3) in metres, base frame; distances are returned in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from voke.config import RobotConfig
from voke.shapes.pcc import pcc_forward, pcc_from_kxy


@dataclass(frozen=True)
class NearestPoses:
    """The nearest training pose of each query pose.

    Attributes:
        index: (M,) index of the nearest training pose (by all key points together).
        tip_mm: (M,) distance of the query's tip from that pose's tip, mm.
        mean_mm: (M,) distance per key point averaged over the key points, mm.
    """

    index: np.ndarray
    tip_mm: np.ndarray
    mean_mm: np.ndarray


class PoseIndex:
    """A KD-tree over training poses, for nearest-pose queries.

    Args:
        poses: (N, K, 3) training key points, metres; frames with a missing (non-finite) key
            point are left out.
        tip: index of the tip key point.

    Raises:
        ValueError: no complete training pose.
    """

    def __init__(self, poses: np.ndarray, tip: int) -> None:
        from scipy.spatial import cKDTree

        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[-1] != 3:
            raise ValueError(f"expected training poses of shape (N, K, 3), got {poses.shape}")
        complete = np.isfinite(poses).all(axis=(1, 2))
        if not complete.any():
            raise ValueError("no training pose with every key point known")
        self.poses = poses[complete]
        self.tip = int(tip)
        self._tree = cKDTree(self.poses.reshape(len(self.poses), -1))

    def __len__(self) -> int:
        return len(self.poses)

    def query(self, poses: np.ndarray) -> NearestPoses:
        """The nearest training pose of each of ``poses`` (M, K, 3) or (K, 3), metres.

        A query with a non-finite coordinate gets index -1 and NaN distances.
        """
        poses = np.asarray(poses, dtype=float)
        single = poses.ndim == 2
        batch = poses[None] if single else poses
        finite = np.isfinite(batch).all(axis=(1, 2))
        index = np.full(len(batch), -1, dtype=int)
        tip_mm = np.full(len(batch), np.nan)
        mean_mm = np.full(len(batch), np.nan)
        if finite.any():
            _, found = self._tree.query(batch[finite].reshape(int(finite.sum()), -1))
            index[finite] = found
            per_point_mm = np.linalg.norm(self.poses[found] - batch[finite], axis=-1) * 1000.0
            tip_mm[finite] = per_point_mm[:, self.tip]
            mean_mm[finite] = per_point_mm.mean(axis=1)
        if single:
            return NearestPoses(index[:1], tip_mm[:1], mean_mm[:1])
        return NearestPoses(index, tip_mm, mean_mm)


def nearest_poses(train: np.ndarray, query: np.ndarray, tip: int) -> NearestPoses:
    """For each query pose (M, K, 3) the nearest of the training poses (N, K, 3), metres."""
    return PoseIndex(train, tip).query(query)


def lookup_predictions(train: np.ndarray, query: np.ndarray, tip: int) -> np.ndarray:
    """The nearest-training-pose lookup's estimates (M, K, 3), metres.

    The baseline of a network that can only return poses it was trained on: each query (its
    true pose) answered by the nearest training pose. Queries with a missing key point get NaN.
    """
    index = PoseIndex(train, tip)
    found = index.query(query).index
    out = np.full(np.shape(query), np.nan)
    out[found >= 0] = index.poses[found[found >= 0]]
    return out


#: cells along each edge of a mask thumbnail (16 cells of 16 pixels for 256-pixel masks)
THUMBNAIL_GRID = 16
#: training frames whose thumbnail distances are averaged
MASK_NEIGHBOURS = 5


def mask_thumbnails(masks: np.ndarray, grid: int = THUMBNAIL_GRID) -> np.ndarray:
    """Each frame's masks as one vector of the share of pixels on per cell.

    Every mask is cut into ``grid`` x ``grid`` square cells of ``S // grid`` pixels (the last
    ``S % grid`` rows and columns are left out).

    Args:
        masks: (N, C, S, S) or (C, S, S) bool or 0/1, S at least ``grid``.
        grid: cells along each edge.

    Returns:
        (N, C * grid^2) or (C * grid^2,) float32, each value in [0, 1].
    """
    masks = np.asarray(masks)
    single = masks.ndim == 3
    batch = masks[None] if single else masks
    n, c, size, _ = batch.shape
    cell = size // grid
    if cell == 0:
        raise ValueError(f"masks of {size} px are smaller than the {grid} x {grid} cells")
    kept = batch[:, :, : grid * cell, : grid * cell].astype(np.uint8, copy=False)
    # integer sums over each cell's rows, then its columns: exact, and a fifth of the time of a
    # float mean (0.17 ms for a 256-pixel pair)
    rows = kept.reshape(n, c, grid, cell, grid * cell).sum(axis=3, dtype=np.uint32)
    cells = rows.reshape(n, c, grid, grid, cell).sum(axis=4, dtype=np.uint32)
    out = (cells.reshape(n, -1) / np.float32(cell * cell)).astype(np.float32)
    return out[0] if single else out


class MaskIndex:
    """The training frames' mask thumbnails, for the distance of new masks from them.

    The distance of a frame is the Euclidean distance of its thumbnail
    (:func:`mask_thumbnails`) from the nearest ``neighbours`` training thumbnails, averaged:
    how unlike every recorded input the network's input is, whatever the network answers.

    Args:
        thumbnails: (N, D) the training frames' thumbnails.
        neighbours: how many nearest training frames are averaged.
    """

    def __init__(self, thumbnails: np.ndarray, neighbours: int = MASK_NEIGHBOURS) -> None:
        self.thumbnails = np.asarray(thumbnails, dtype=np.float32)
        if self.thumbnails.ndim != 2 or len(self.thumbnails) == 0:
            raise ValueError(f"expected thumbnails (N, D), got {self.thumbnails.shape}")
        self.neighbours = int(min(neighbours, len(self.thumbnails)))
        self._norms = np.einsum("nd,nd->n", self.thumbnails, self.thumbnails)

    def distance(self, thumbnails: np.ndarray) -> np.ndarray:
        """(M,) distances of thumbnails (M, D) from the training ones (unitless, >= 0)."""
        q = np.atleast_2d(np.asarray(thumbnails, dtype=np.float32))
        if q.shape[1] != self.thumbnails.shape[1]:
            raise ValueError(
                f"thumbnails of {q.shape[1]} values, the training ones have "
                f"{self.thumbnails.shape[1]} (another mask size?)"
            )
        # (N, M), the training rows times the queries; one query (live) without BLAS, whose
        # threads cost more than so small a product under load
        if len(q) == 1:
            cross = np.einsum("nd,md->nm", self.thumbnails, q)
        else:
            cross = self.thumbnails @ q.T
        squared = self._norms[:, None] + np.einsum("md,md->m", q, q)[None] - 2 * cross
        nearest = np.partition(np.maximum(squared, 0.0), self.neighbours - 1, axis=0)
        return np.sqrt(nearest[: self.neighbours]).mean(axis=0).astype(float)


@dataclass(frozen=True)
class NoveltyThreshold:
    """Where the error starts to grow with the novelty.

    Attributes:
        threshold_mm: estimates farther than this from every training pose are flagged, mm.
        base_error_mm: the median tip error of the frames with the lowest novelty (the bins up
            to the first quarter of the frames), mm.
        factor: the error growth that defines "starts to grow" (the threshold is the lowest
            novelty whose bin's median error exceeds ``factor * base_error_mm``).
        n_frames: frames it was taken from.
    """

    threshold_mm: float
    base_error_mm: float
    factor: float
    n_frames: int


def novelty_threshold(
    novelty_mm: np.ndarray, error_mm: np.ndarray, factor: float = 2.0, n_bins: int = 8
) -> NoveltyThreshold:
    """The novelty at which the error starts to grow, from validation frames.

    The frames are sorted by novelty and cut into ``n_bins`` bins of equal count. The base
    error is the median error of the first quarter of the frames (at least one bin); the
    threshold is the lower novelty edge of the first bin whose median error exceeds ``factor``
    times it. When no bin does, the threshold is the largest novelty seen (nothing the
    validation split held would be flagged).

    Args:
        novelty_mm: (M,) distance of each estimate from the nearest training pose, mm.
        error_mm: (M,) the estimate's tip error, mm.
        factor: how much larger than the base error counts as grown.
        n_bins: number of bins.

    Raises:
        ValueError: fewer frames than bins, or shapes that differ.
    """
    novelty_mm = np.asarray(novelty_mm, dtype=float)
    error_mm = np.asarray(error_mm, dtype=float)
    if novelty_mm.shape != error_mm.shape:
        raise ValueError(f"novelty {novelty_mm.shape} and error {error_mm.shape} differ in shape")
    ok = np.isfinite(novelty_mm) & np.isfinite(error_mm)
    if ok.sum() < n_bins:
        raise ValueError(f"need at least {n_bins} frames to place a threshold, got {ok.sum()}")
    order = np.argsort(novelty_mm[ok], kind="stable")
    novelty, error = novelty_mm[ok][order], error_mm[ok][order]
    bins = np.array_split(np.arange(len(novelty)), n_bins)
    n_base = max(1, n_bins // 4)
    base = float(np.median(error[np.concatenate(bins[:n_base])]))
    threshold = float(novelty[-1])
    for b in bins[n_base:]:
        if np.median(error[b]) > factor * base:
            threshold = float(novelty[b[0]])
            break
    return NoveltyThreshold(threshold, base, float(factor), int(len(novelty)))


def separating_threshold(
    score: np.ndarray, error_mm: np.ndarray, large_mm: float, small_mm: float
) -> float | None:
    """The score that best separates frames with large errors from frames with small ones.

    Over the frames with an error above ``large_mm`` and those below ``small_mm``, the
    threshold maximises the share of large-error frames above it less the share of
    small-error frames above it; where one range of thresholds does that best (two groups
    that separate leave a gap), its middle. Use it where the error does not grow gradually
    with the score but jumps (a fit that converged or ran off).

    Args:
        score: (M,) a score that is higher for worse frames.
        error_mm: (M,) each frame's error, mm.
        large_mm: errors above this should be flagged, mm.
        small_mm: errors below this should not, mm.

    Returns:
        The threshold (flag ``score > threshold``), or None without frames of either kind.
    """
    score = np.asarray(score, dtype=float)
    error_mm = np.asarray(error_mm, dtype=float)
    ok = np.isfinite(score) & np.isfinite(error_mm)
    large, small = score[ok & (error_mm > large_mm)], score[ok & (error_mm < small_mm)]
    if len(large) == 0 or len(small) == 0:
        return None
    values = np.unique(np.concatenate([large, small]))
    gain = np.array(
        [np.mean(large > v) - np.mean(small > v) for v in values]
    )  # flagging above each value
    best = values[gain >= gain.max() - 1e-12]
    lo = best.min()
    above = values[values > best.max()]
    hi = above.min() if len(above) else best.max()
    return float((lo + hi) / 2) if len(above) else float(lo)


@dataclass(frozen=True)
class FlagRates:
    """How well a novelty flag separates large errors from small ones.

    Attributes:
        large_flagged: share of the frames with an error above ``large_mm`` that are flagged.
        small_flagged: share of the frames with an error below ``small_mm`` that are flagged.
        n_large, n_small: how many frames each share counts.
        large_mm, small_mm: the two error limits, mm.
    """

    large_flagged: float
    small_flagged: float
    n_large: int
    n_small: int
    large_mm: float
    small_mm: float


def flag_rates(
    flagged: np.ndarray, error_mm: np.ndarray, large_mm: float, small_mm: float
) -> FlagRates:
    """Hit rates of a flag (M,) bool against the errors (M,) mm (NaN where none is known)."""
    flagged = np.asarray(flagged, dtype=bool)
    error_mm = np.asarray(error_mm, dtype=float)
    large, small = error_mm > large_mm, error_mm < small_mm
    return FlagRates(
        float(flagged[large].mean()) if large.any() else float("nan"),
        float(flagged[small].mean()) if small.any() else float("nan"),
        int(large.sum()),
        int(small.sum()),
        float(large_mm),
        float(small_mm),
    )


# --------------------------------------------------------------------------------------------
# A recording's coverage
# --------------------------------------------------------------------------------------------


def random_kxy(robot: RobotConfig, n: int, seed: int = 0) -> np.ndarray:
    """``n`` random bending components (n, sections, 2), 1/m, within the robot's limits.

    Each section's ``(kappa cos phi, kappa sin phi)`` is uniform over the disc of radius
    ``motion.max_curvature``; for the planar ``strokes`` motion (fish tail) ``kappa sin phi`` is
    0 and ``kappa cos phi`` uniform in [-max, max].
    """
    rng = np.random.default_rng([seed, 0xC0DE])
    kmax = np.asarray(robot.motion.max_curvature, dtype=float)
    shape = (n, robot.n_sections)
    if robot.motion.kind == "strokes":
        kx = rng.uniform(-1.0, 1.0, size=shape) * kmax
        return np.stack([kx, np.zeros(shape)], axis=-1)
    radius = np.sqrt(rng.uniform(0.0, 1.0, size=shape)) * kmax
    angle = rng.uniform(0.0, 2 * np.pi, size=shape)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


def keypoints_of_kxy(kxy: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """PCC key points (N, K, 3), metres, of bending components (N, sections, 2), 1/m."""
    lengths = np.asarray(robot.sections_m, dtype=float)
    s = np.minimum(np.asarray(robot.keypoint_s_m, dtype=float), lengths.sum())
    out = np.empty((len(kxy), len(s), 3))
    for i, k in enumerate(np.asarray(kxy, dtype=float)):
        kappa, phi = pcc_from_kxy(k)
        out[i] = pcc_forward(kappa, phi, lengths, s)[:, :3, 3]
    return out


def _voxels(points_m: np.ndarray, voxel_mm: float) -> set[tuple[int, int, int]]:
    cells = np.floor(np.asarray(points_m)[np.isfinite(points_m).all(axis=1)] * 1000 / voxel_mm)
    return set(map(tuple, cells.astype(int)))


def workspace_fill(
    tips_m: np.ndarray, reachable_m: np.ndarray, voxel_mm: float = 10.0
) -> tuple[float, int, int]:
    """The share of the tip's reachable workspace that a recording visits.

    Both point sets are cut into cubes of ``voxel_mm``; the share is the number of reachable
    cubes the recording's tips fall in over the number of reachable cubes.

    Args:
        tips_m: (N, 3) the recording's tip positions, metres.
        reachable_m: (M, 3) tip positions of random poses within the robot's limits, metres
            (:func:`random_kxy`, :func:`keypoints_of_kxy`).
        voxel_mm: the cube's edge, mm.

    Returns:
        (share 0..1, cubes visited, reachable cubes).
    """
    reachable = _voxels(reachable_m, voxel_mm)
    visited = _voxels(tips_m, voxel_mm) & reachable
    return len(visited) / max(len(reachable), 1), len(visited), len(reachable)


@dataclass(frozen=True)
class SectionSpread:
    """How much of one section's bending range a recording spans.

    Attributes:
        section: 1-based section number.
        kappa_min, kappa_max, kappa_std: the curvature's range and spread, 1/m.
        kappa_limit: the robot's largest curvature for the section, 1/m.
        phi_covered: share of the bending-plane angle's 36 sectors of 10 degrees visited while
            the section bends by more than 10 % of its limit (0..1).
    """

    section: int
    kappa_min: float
    kappa_max: float
    kappa_std: float
    kappa_limit: float
    phi_covered: float


def section_spread(kappa: np.ndarray, phi: np.ndarray, robot: RobotConfig) -> list[SectionSpread]:
    """Per section the spread of a recording's PCC parameters (N, sections), 1/m and radians."""
    kappa, phi = np.asarray(kappa, dtype=float), np.asarray(phi, dtype=float)
    out = []
    for j, limit in enumerate(robot.motion.max_curvature):
        k, p = kappa[:, j], phi[:, j]
        ok = np.isfinite(k) & np.isfinite(p)
        bent = ok & (np.abs(k) > 0.1 * limit)
        sectors = np.unique(np.floor(np.mod(p[bent], 2 * np.pi) / (2 * np.pi) * 36).astype(int))
        k = k[ok]
        out.append(
            SectionSpread(
                j + 1,
                float(k.min()) if len(k) else float("nan"),
                float(k.max()) if len(k) else float("nan"),
                float(k.std()) if len(k) else float("nan"),
                float(limit),
                len(sectors) / 36.0,
            )
        )
    return out


@dataclass(frozen=True)
class BlockDistance:
    """How far one held-out block of a recording lies from the rest.

    Attributes:
        block: 1-based block number in time order.
        n_frames: frames in the block.
        tip_mean_mm, tip_max_mm: distance of the block's tips from the nearest pose outside the
            block (by all key points), mean and maximum, mm.
        mean_mm: the distance averaged over the key points, mean over the block, mm.
    """

    block: int
    n_frames: int
    tip_mean_mm: float
    tip_max_mm: float
    mean_mm: float


def block_distances(
    keypoints: np.ndarray, time_s: np.ndarray, tip: int, blocks: int = 10
) -> list[BlockDistance]:
    """Hold out each of ``blocks`` consecutive blocks of time in turn and measure its distance.

    The last block is what a 90/10 block split tests on; the others say whether another cut
    would have been easier or harder.

    Args:
        keypoints: (N, K, 3) true key points, metres.
        time_s: (N,) frame times, seconds.
        tip: index of the tip key point.
        blocks: number of equal blocks (at least 2).
    """
    if blocks < 2:
        raise ValueError(f"blocks must be at least 2, got {blocks}")
    order = np.argsort(np.asarray(time_s), kind="stable")
    parts = np.array_split(order, blocks)
    out = []
    for b, held in enumerate(parts):
        rest = np.concatenate([p for i, p in enumerate(parts) if i != b])
        found = nearest_poses(keypoints[rest], keypoints[held], tip)
        out.append(
            BlockDistance(
                b + 1,
                len(held),
                float(np.nanmean(found.tip_mm)),
                float(np.nanmax(found.tip_mm)),
                float(np.nanmean(found.mean_mm)),
            )
        )
    return out


@dataclass(frozen=True)
class CoverageSummary:
    """``voke dataset coverage``: how a recording covers its robot's poses.

    Attributes:
        dataset: the dataset's name.
        n_frames: frames with complete key points.
        duration_s: time from the first to the last frame, seconds.
        length_m: the robot's length, metres.
        voxel_mm: the workspace cube's edge, mm.
        workspace_share: share of the tip's reachable cubes visited (0..1).
        cubes_visited, cubes_reachable: the two counts behind it.
        sections: per section spread (empty without PCC ground truth).
        blocks: per held-out block its distance from the rest.
        test_block: the block a 90/10 block split tests on (the last), as ``blocks[-1]``.
    """

    dataset: str
    n_frames: int
    duration_s: float
    length_m: float
    voxel_mm: float
    workspace_share: float
    cubes_visited: int
    cubes_reachable: int
    sections: list[SectionSpread]
    blocks: list[BlockDistance]

    @property
    def test_block(self) -> BlockDistance:
        return self.blocks[-1]


def summarise_coverage(
    name: str,
    keypoints: np.ndarray,
    time_s: np.ndarray,
    robot: RobotConfig,
    pcc: np.ndarray | None = None,
    voxel_mm: float = 10.0,
    blocks: int = 10,
    n_reachable: int = 20000,
) -> CoverageSummary:
    """The coverage summary of a recording.

    Args:
        name: the dataset's name.
        keypoints: (N, K, 3) true key points, metres.
        time_s: (N,) frame times, seconds.
        robot: the robot (key points, limits).
        pcc: (N, sections, 2) per section (kappa, phi), 1/m and radians, or None.
        voxel_mm: the workspace cube's edge, mm.
        blocks: held-out blocks for :func:`block_distances`.
        n_reachable: random poses within the robot's limits that sample its tip's workspace.
    """
    complete = np.isfinite(keypoints).all(axis=(1, 2))
    if complete.sum() < blocks:
        raise ValueError(
            f"{name}: {int(complete.sum())} frames with every key point known, fewer than the "
            f"{blocks} blocks"
        )
    kp, t = keypoints[complete], np.asarray(time_s)[complete]
    tip = tip_of(robot)
    reachable = keypoints_of_kxy(random_kxy(robot, n_reachable), robot)[:, tip]
    share, visited, total = workspace_fill(kp[:, tip], reachable, voxel_mm)
    sections: list[SectionSpread] = []
    if pcc is not None and np.isfinite(pcc[complete]).any():
        p = np.asarray(pcc)[complete]
        sections = section_spread(p[..., 0], p[..., 1], robot)
    return CoverageSummary(
        name,
        int(len(kp)),
        float(t.max() - t.min()),
        float(robot.length_m),
        float(voxel_mm),
        share,
        visited,
        total,
        sections,
        block_distances(kp, t, tip, blocks),
    )


def coverage_markdown(summary: CoverageSummary) -> str:
    """The summary as a short Markdown report."""
    pct = 100.0 / (summary.length_m * 1000.0)
    test = summary.test_block
    lines = [
        f"# Coverage of {summary.dataset}",
        "",
        f"- {summary.n_frames} frames over {summary.duration_s:.1f} s",
        f"- tip workspace filled: {100 * summary.workspace_share:.1f} % of the "
        f"{summary.cubes_reachable} reachable {summary.voxel_mm:g} mm cubes "
        f"({summary.cubes_visited} visited)",
        f"- last block (a 90/10 block split's test frames): its tips lie "
        f"{test.tip_mean_mm:.1f} mm ({test.tip_mean_mm * pct:.2f} % of the length) from the "
        f"nearest other pose on average, {test.tip_max_mm:.1f} mm at most",
        "",
    ]
    if summary.sections:
        lines += [
            "| section | kappa min 1/m | kappa max 1/m | kappa std 1/m | limit 1/m | "
            "bending directions visited |",
            "| ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        lines += [
            f"| {s.section} | {s.kappa_min:.2f} | {s.kappa_max:.2f} | {s.kappa_std:.2f} | "
            f"{s.kappa_limit:.2f} | {100 * s.phi_covered:.0f} % |"
            for s in summary.sections
        ]
        lines.append("")
    lines += [
        "| held-out block | frames | tip mean mm | tip max mm | mean over key points mm |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    lines += [
        f"| {b.block} | {b.n_frames} | {b.tip_mean_mm:.1f} | {b.tip_max_mm:.1f} | {b.mean_mm:.1f} |"
        for b in summary.blocks
    ]
    return "\n".join(lines) + "\n"


def tip_of(robot: RobotConfig) -> int:
    """Index of the tip key point: the one farthest along the backbone."""
    return int(np.argmax(robot.keypoint_s_m))
