"""The run folder written by ``voke train`` and the loader used by evaluation and the live engine.

::

    runs/NAME/
      run.yaml          format voke-run/1, dataset, cameras, network name and output size,
                        target kind, versions, world size
      train.yaml        the resolved TrainConfig (with its preprocess section)
      preprocess.yaml   the resolved PreprocessConfig (same as train.yaml's, for readers)
      network.yaml      name, output_size, dropout, in_channels, parameters
      robot.yaml        the robot (key point names and arc lengths, section lengths)
      rig.yaml          the cameras with the crop boxes the masks were made with
      backgrounds/      CAMERA.png: copies of the cameras' images of the empty scene (the
                        rig's background_file), which rig.yaml names relative to the run
      calibration/      CAMERA.yml: copies of the cameras' calibration files, likewise
      targets.json      target kind, names, training mean and std
      splits.json       frame numbers of the train / val / test splits
      metrics.csv       one row per epoch
      best.pt           weights with the lowest validation loss (state dict)
      last.pt           the full checkpoint of the last finished epoch (for --resume)
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from voke.config import (
    CropConfig,
    PreprocessConfig,
    RigConfig,
    RobotConfig,
    TrainConfig,
    load_config,
    load_rig,
)
from voke.data.dataset import Dataset
from voke.io import atomic_write_bytes, atomic_write_text
from voke.nets import build_net
from voke.preprocess import preprocess_pair, rig_backgrounds, rig_crops
from voke.training.targets import TargetCodec

RUN_FORMAT = "voke-run/1"
#: the run's folders of the cameras' background images and calibration files
BACKGROUNDS_DIRNAME = "backgrounds"
CALIBRATION_DIRNAME = "calibration"


def write_json(path: str | os.PathLike, data: object) -> None:
    """Write JSON atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be loaded; the message names the file."""


def _checkpoint_problem(err: Exception) -> str:
    """Why ``torch.load`` refused a file, in the user's terms."""
    if isinstance(err, pickle.UnpicklingError) and "weights only" in str(err).lower():
        return "it holds Python objects besides tensors, never loaded (they could run code)"
    return "the file is truncated, corrupt or not a PyTorch file"


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict:
    """Load a checkpoint written by ``voke train`` (``best.pt``, ``last.pt``).

    Only tensors and plain containers are read (``torch.load(weights_only=True)``): a file cannot
    run code when it is loaded.

    Returns:
        The checkpoint dict; it has a ``model`` state dict.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is empty, truncated, corrupt, holds other objects, or is not a
            checkpoint of ``voke train``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (has the run finished an epoch?)")
    try:
        checkpoint = torch.load(path, map_location=device, weights_only=True)
    except OSError:
        raise
    except Exception as err:  # torch.load raises many types for a bad file (EOFError, ...)
        raise CheckpointError(
            f"{path}: cannot load the checkpoint: {_checkpoint_problem(err)}"
        ) from None
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("model"), dict):
        raise CheckpointError(f"{path}: not a checkpoint of 'voke train' (no model weights)")
    return checkpoint


def load_weights(module: torch.nn.Module, weights: dict, path: Path, network: str) -> None:
    """Load a state dict into ``module``, as a one-line error when it does not fit.

    Args:
        module: the network built from the run's files.
        weights: a state dict from :func:`load_checkpoint`.
        path: the checkpoint file, for the message.
        network: the network's name, for the message.

    Raises:
        CheckpointError: other layers or shapes than ``network`` has (another network's file).
    """
    try:
        module.load_state_dict(weights)
    except RuntimeError:  # load_state_dict: missing or unexpected keys, size mismatches
        raise CheckpointError(
            f"{path}: the weights do not fit network {network!r} of this run (another "
            f"network's checkpoint?)"
        ) from None


def _robot_geometry(robot: RobotConfig) -> tuple:
    """What a trained network's outputs depend on (not the colour, stripes or motion).

    Sections, length, key points' names and arc lengths, rounded to a nanometre.
    """
    return (
        tuple(round(v, 9) for v in robot.sections_m),
        round(robot.length_m, 9),
        robot.keypoint_names,
        tuple(round(v, 9) for v in robot.keypoint_s_m),
    )


def check_run_fits(
    run_dir: str | os.PathLike,
    run_robot: RobotConfig,
    run_cameras: Sequence[str],
    *,
    where: str,
    robot: RobotConfig | None = None,
    cameras: Sequence[str] | None = None,
    keypoints: Sequence[str] | None = None,
    rig: RigConfig | None = None,
    run_rig: RigConfig | None = None,
) -> None:
    """Check that what a run is used with is what it was trained for, before any work starts.

    Called by evaluation, the live engine, ``ShapeSensor``, ``voke train --resume`` and export.

    Args:
        run_dir: the run folder, for the message.
        run_robot: the run's robot (robot.yaml).
        run_cameras: the run's cameras in input order (run.yaml).
        where: what the other side is (a dataset folder, a robot file, a source), for the
            message.
        robot: a robot to use the run with (a dataset's, a simulated source's): its sections,
            length and key points must be the run's.
        cameras: camera names (a dataset's): the run's, in the run's order.
        keypoints: key point names (a dataset's): the run's.
        rig: cameras to read frames from: each of the run's cameras, at the run rig's image
            size when ``run_rig`` is given.
        run_rig: the run's rig (rig.yaml), or None.

    Raises:
        ValueError: the first mismatch, naming both sides.
    """
    run_cameras = tuple(run_cameras)
    if robot is not None and _robot_geometry(robot) != _robot_geometry(run_robot):
        raise ValueError(
            f"{where}: robot {robot.name!r} (sections {list(robot.sections_m)} m, key points "
            f"{dict(zip(robot.keypoint_names, robot.keypoint_s_m))}) is not the robot run "
            f"{run_dir} was trained for, {run_robot.name!r} (sections "
            f"{list(run_robot.sections_m)} m, key points "
            f"{dict(zip(run_robot.keypoint_names, run_robot.keypoint_s_m))})"
        )
    if keypoints is not None and tuple(keypoints) != run_robot.keypoint_names:
        raise ValueError(
            f"{where}: key points {list(keypoints)} differ from run {run_dir}'s "
            f"{list(run_robot.keypoint_names)}"
        )
    if cameras is not None and tuple(cameras) != run_cameras:
        raise ValueError(
            f"{where}: cameras {list(cameras)} differ from run {run_dir}'s {list(run_cameras)}"
        )
    if rig is not None:
        for name in run_cameras:
            if name not in rig.camera_names:
                raise ValueError(
                    f"{where}: rig {rig.name!r} has no camera {name!r} (run {run_dir} needs "
                    f"{list(run_cameras)})"
                )
            if run_rig is not None and name in run_rig.camera_names:
                size, trained = rig.camera(name).image_size, run_rig.camera(name).image_size
                if tuple(size) != tuple(trained):
                    raise ValueError(
                        f"{where}: camera {name!r} gives {size[0]}x{size[1]} images, run "
                        f"{run_dir} was trained on {trained[0]}x{trained[1]}"
                    )


def _check_dataset(
    run_dir: Path, run_robot: RobotConfig, run_cameras: Sequence[str], dataset: Dataset
) -> None:
    meta = dataset.meta
    check_run_fits(
        run_dir,
        run_robot,
        run_cameras,
        where=str(dataset.root),
        robot=meta.robot,
        cameras=meta.cameras,
        keypoints=meta.keypoints,
    )


def check_dataset_fits_run(run_dir: str | os.PathLike, dataset: Dataset) -> None:
    """Check that ``dataset`` has the robot, cameras and key points of the run in ``run_dir``.

    For ``train --resume``, before the run is loaded; ValueError naming both otherwise.
    """
    run_dir = Path(run_dir)
    robot = load_config(run_dir / "robot.yaml", RobotConfig)
    _check_dataset(run_dir, robot, read_run_meta(run_dir)["cameras"], dataset)


def read_run_meta(run_dir: str | os.PathLike) -> dict:
    """run.yaml as a dict; FileNotFoundError / ValueError when ``run_dir`` is no run."""
    path = Path(run_dir) / "run.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (is {run_dir} a run folder of 'voke train'?)")
    meta = yaml.safe_load(path.read_text())
    if not isinstance(meta, dict) or meta.get("format") != RUN_FORMAT:
        raise ValueError(f"{path}: expected format {RUN_FORMAT!r}, got {meta!r:.80}")
    return meta


@dataclass
class LoadedRun:
    """A trained run, ready to predict.

    Attributes:
        path: the run folder.
        meta: run.yaml.
        net: the network in eval mode (CPU), best weights by default.
        codec: target kind and training statistics.
        train_cfg: the training config.
        preprocess: the preprocessing config the network was trained with.
        robot: the robot.
        rig: the cameras with the crop boxes used.
        cameras: camera names in input-channel order.
        crops: one crop box (or None) per camera, same order.
        backgrounds: one image of the empty scene, (H, W, 3) uint8 RGB, (or None) per camera,
            same order.
    """

    path: Path
    meta: dict
    net: torch.nn.Module
    codec: TargetCodec
    train_cfg: TrainConfig
    preprocess: PreprocessConfig
    robot: RobotConfig
    rig: RigConfig | None
    cameras: tuple[str, ...]
    crops: list[CropConfig | None]
    backgrounds: list[np.ndarray | None]

    @property
    def kind(self) -> str:
        return self.codec.kind

    def check_fits(self, where: str, **used_with) -> None:
        """:func:`check_run_fits` for this run: ``robot``, ``cameras``, ``keypoints``, ``rig``."""
        check_run_fits(
            self.path, self.robot, self.cameras, where=where, run_rig=self.rig, **used_with
        )

    def check_dataset(self, dataset: Dataset) -> None:
        """Check that ``dataset`` has this run's robot, cameras and key points."""
        _check_dataset(self.path, self.robot, self.cameras, dataset)

    def masks(self, images: list[np.ndarray]) -> np.ndarray:
        """The network input (C, S, S) bool from one raw RGB image per camera (run's order)."""
        return preprocess_pair(images, self.crops, self.preprocess, self.backgrounds)

    @torch.no_grad()
    def predict_outputs(self, masks: np.ndarray) -> np.ndarray:
        """Raw network outputs (B, D) for masks (B, C, S, S) (bool or 0/1)."""
        x = torch.from_numpy(np.ascontiguousarray(masks, dtype=np.float32))
        return self.net(x).numpy()

    def predict_keypoints(self, masks: np.ndarray) -> np.ndarray:
        """Key points in metres, base frame: (C, S, S) -> (K, 3), or (B, C, S, S) -> (B, K, 3)."""
        masks = np.asarray(masks)
        single = masks.ndim == 3
        batch = masks[None] if single else masks
        points = self.codec.keypoints(self.predict_outputs(batch), self.robot)
        return points[0] if single else points


def load_run(run_dir: str | os.PathLike, weights: str = "best", device: str = "cpu") -> LoadedRun:
    """Load a run folder for prediction.

    Args:
        run_dir: the folder ``voke train --out`` wrote.
        weights: ``best`` (lowest validation loss) or ``last``.
        device: torch device for the network.
    """
    run_dir = Path(run_dir)
    meta = read_run_meta(run_dir)
    train_cfg = load_config(run_dir / "train.yaml", TrainConfig)
    robot = load_config(run_dir / "robot.yaml", RobotConfig)
    rig_path = run_dir / "rig.yaml"
    rig = load_rig(rig_path) if rig_path.is_file() else None
    codec = TargetCodec.from_dict(json.loads((run_dir / "targets.json").read_text()))
    net = build_net(
        meta["net"],
        meta["output_size"],
        train_cfg.dropout,
        in_channels=len(meta["cameras"]),
        input_size=train_cfg.preprocess.output_size,
    )
    if weights not in ("best", "last"):
        raise ValueError(f"weights must be 'best' or 'last', got {weights!r}")
    path = run_dir / f"{weights}.pt"
    load_weights(net, load_checkpoint(path, device)["model"], path, meta["net"])
    net.to(device).eval()
    cameras = tuple(meta["cameras"])
    return LoadedRun(
        run_dir,
        meta,
        net,
        codec,
        train_cfg,
        train_cfg.preprocess,
        robot,
        rig,
        cameras,
        rig_crops(rig, cameras),
        rig_backgrounds(rig, cameras),
    )


def _copy_into_run(source: str, run_dir: Path, folder: str, name: str, suffix: str) -> str:
    """Copy ``source`` to ``RUN/folder/name<suffix>`` atomically; the copy's run-relative path."""
    copy = f"{folder}/{name}{Path(source).suffix or suffix}"
    atomic_write_bytes(run_dir / copy, Path(source).read_bytes())
    return copy


def rig_with_run_files(rig: RigConfig, run_dir: str | os.PathLike) -> RigConfig:
    """Copy each camera's ``calibration_file`` and ``background_file`` into the run.

    The copies are ``RUN/calibration/CAMERA.yml`` and ``RUN/backgrounds/CAMERA.png`` (each with
    its source's suffix), written atomically; the returned rig names them relative to the run
    folder, where its rig.yaml lies, so the run stays whole when it is moved to another machine
    or the originals change.

    Args:
        rig: the cameras, with absolute file paths (as :func:`load_rig` gives).
        run_dir: the run folder.

    Raises:
        OSError: a file cannot be read or written.
    """
    run_dir = Path(run_dir)
    cameras = []
    for cam in rig.cameras:
        files = {}
        if cam.calibration_file is not None:
            files["calibration_file"] = _copy_into_run(
                cam.calibration_file, run_dir, CALIBRATION_DIRNAME, cam.name, ".yml"
            )
        if cam.background_file is not None:
            files["background_file"] = _copy_into_run(
                cam.background_file, run_dir, BACKGROUNDS_DIRNAME, cam.name, ".png"
            )
        cameras.append(dataclasses.replace(cam, **files))
    return dataclasses.replace(rig, cameras=tuple(cameras))
