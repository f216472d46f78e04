"""Train/validation/test splits by contiguous blocks of time.

Neighbouring frames of a video are near-duplicates, so a split by shuffled frames puts copies of
the test frames into the training set and inflates test scores. VOKE cuts the time line instead:
the frames, in time order, fall into ``blocks`` equal blocks; the last ``1 - train_fraction`` of
every block is test, and the last ``val_fraction`` of what remains of the block is validation.
A ``split`` column in frames.csv, when present, wins. The paper's protocol, frames shuffled
before the cut (:func:`shuffled_split`), is there to compare with published figures.
"""

from __future__ import annotations

import numpy as np

SPLIT_NAMES = ("train", "val", "test")


def block_split(
    time_s: np.ndarray, train_fraction: float, val_fraction: float, blocks: int = 1
) -> np.ndarray:
    """Assign each frame to ``train``, ``val`` or ``test`` by contiguous blocks of time.

    Args:
        time_s: (N,) frame times, seconds (any order).
        train_fraction: share of each block used for training and validation (0..1].
        val_fraction: share of that training part kept for validation [0..1).
        blocks: number of equal, consecutive blocks of frames.

    Returns:
        (N,) array of split names.
    """
    if not 0 < train_fraction <= 1 or not 0 <= val_fraction < 1:
        raise ValueError(
            f"expected 0 < train_fraction <= 1 and 0 <= val_fraction < 1, got {train_fraction} "
            f"and {val_fraction}"
        )
    n = len(time_s)
    if blocks < 1 or blocks > max(n, 1):
        raise ValueError(f"expected 1 <= blocks <= number of frames ({n}), got {blocks}")
    order = np.argsort(np.asarray(time_s), kind="stable")
    split = np.empty(n, dtype=object)
    for block in np.array_split(order, blocks):
        m = len(block)
        n_fit = int(round(m * train_fraction))
        n_val = int(round(n_fit * val_fraction))
        split[block[: n_fit - n_val]] = "train"
        split[block[n_fit - n_val : n_fit]] = "val"
        split[block[n_fit:]] = "test"
    return split.astype(str)


def shuffled_split(n: int, train_fraction: float, val_fraction: float, seed: int) -> np.ndarray:
    """Assign ``n`` frames to ``train``, ``val`` or ``test`` in a seeded random order.

    The shares are those of :func:`block_split` with one block; only the order differs.

    Returns:
        (n,) array of split names.
    """
    order = np.random.default_rng([seed, 0x5917]).permutation(n)
    in_order = block_split(np.arange(n, dtype=float), train_fraction, val_fraction, 1)
    split = np.empty(n, dtype=in_order.dtype)
    split[order] = in_order
    return split


def resolve_split(
    time_s: np.ndarray,
    column: np.ndarray | None,
    train_fraction: float,
    val_fraction: float,
    blocks: int = 1,
    mode: str = "blocks",
    seed: int = 0,
) -> np.ndarray:
    """The split of every frame.

    The dataset's ``split`` column where it has one, else blocks of time (``mode="blocks"``) or a
    seeded shuffle (``mode="shuffled"``).

    A column that names ``train`` and ``test`` frames but no ``val`` frame gets its validation
    frames carved from the end of each contiguous run of training frames. Frames whose cell is
    empty are left out (``""``). A column that is entirely empty is ignored.

    Args:
        time_s: (N,) frame times, seconds.
        column: (N,) the frames.csv ``split`` column, or None.
        train_fraction: share of each block used for training and validation, (0..1] (see
            :func:`block_split`).
        val_fraction: share of that training part kept for validation, [0..1) (see
            :func:`block_split`).
        blocks: number of equal, consecutive blocks of frames (see :func:`block_split`).
        mode: ``blocks`` or ``shuffled`` (:func:`shuffled_split`).
        seed: the shuffle's seed.

    Returns:
        (N,) ``train``/``val``/``test``/``""``.
    """
    if column is None or not any(column):
        if mode == "shuffled":
            return shuffled_split(len(time_s), train_fraction, val_fraction, seed)
        return block_split(time_s, train_fraction, val_fraction, blocks)
    split = np.asarray(column).astype(str).copy()
    unknown = sorted(set(split) - {"", *SPLIT_NAMES})
    if unknown:
        raise ValueError(f"split column: expected {SPLIT_NAMES} or empty, got {unknown}")
    if "train" not in split:
        raise ValueError("split column names no 'train' frame")
    if "val" not in split and val_fraction > 0:
        train = np.flatnonzero(split == "train")
        order = train[np.argsort(np.asarray(time_s)[train], kind="stable")]
        runs = np.split(order, np.flatnonzero(np.diff(order) != 1) + 1)
        for run in runs:
            n_val = int(round(len(run) * val_fraction))
            if n_val:
                split[run[-n_val:]] = "val"
    return split


def recipe_split(time_s: np.ndarray, column: np.ndarray | None, cfg) -> np.ndarray:
    """:func:`resolve_split` with a training recipe's split settings.

    Args:
        time_s: (N,) frame times, seconds.
        column: (N,) the frames.csv ``split`` column, or None.
        cfg: a :class:`voke.config.TrainConfig` (``split``, ``train_fraction``,
            ``val_fraction``, ``split_blocks``, ``seed``).
    """
    return resolve_split(
        time_s,
        column,
        cfg.train_fraction,
        cfg.val_fraction,
        cfg.split_blocks,
        mode=cfg.split,
        seed=cfg.seed,
    )


def split_indices(split: np.ndarray) -> dict[str, np.ndarray]:
    """``{train, val, test: sorted frame indices}`` from a per-frame split array."""
    return {name: np.flatnonzero(split == name) for name in SPLIT_NAMES}
