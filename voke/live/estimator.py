"""A trained run as the pipeline's preprocess and infer steps, with the optional refinement.

:class:`Estimator` (:meth:`Estimator.from_run`) bundles the masks, the forward pass and the
decoding (:func:`output_decoder`) of a run, gives the synchronous path ``estimate(images)`` that
``voke bench`` times, and builds a :class:`~voke.live.engine.Pipeline` on a source;
:class:`SilhouetteRefiner` is the live refinement step on the masks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from voke.live.engine import Pipeline
from voke.refine import (
    CameraGeometry,
    RefineConfig,
    Refinement,
    refine_silhouette,
    start_from_keypoints,
)
from voke.shapes.pcc import pcc_to_kxy
from voke.sources import FrameSource, StereoFrame


def output_decoder(codec, robot) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]:
    """The decoding of a run's network outputs.

    Args:
        codec: the run's ``voke.training.targets.TargetCodec`` (kind, training mean and std).
        robot: the run's robot (key point arc lengths, section lengths for PCC runs).

    Returns:
        ``(B, D) outputs -> ((B, K, 3) key points, metres, base frame; (B, n, 2) kappa (1/m),
        phi (rad) per section for PCC runs, else None)``.
    """
    from voke.shapes.pcc import pcc_from_kxy

    def decode(outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        keypoints = codec.keypoints(outputs, robot)
        if codec.kind != "pcc":
            return keypoints, None
        kappa, phi = pcc_from_kxy(codec.decode(outputs).reshape(len(outputs), -1, 2))
        return keypoints, np.stack([kappa, phi], axis=-1)

    return decode


class SilhouetteRefiner:
    """The live refinement step: a network estimate moved onto its masks (:mod:`voke.refine`).

    Args:
        cameras: the cameras' geometry in mask order (intrinsics, measured ``T_base_cam``,
            crop boxes), e.g. :func:`voke.refine.rig_cameras`.
        robot: the run's robot.
        cfg: the fit's settings.
        max_residual_px: an estimate whose residual exceeds this in some camera (image
            pixels) is doubtful.
        min_matched: ... or whose share of outline points that found the mask's edge falls
            below this in some camera.
    """

    def __init__(
        self,
        cameras: Sequence[CameraGeometry],
        robot,
        cfg: RefineConfig | None = None,
        max_residual_px: float = 3.0,
        min_matched: float = 0.6,
    ) -> None:
        self.cameras = list(cameras)
        self.robot = robot
        self.cfg = cfg or RefineConfig()
        self.max_residual_px = max_residual_px
        self.min_matched = min_matched

    def __call__(
        self, masks: np.ndarray, keypoints: np.ndarray, pcc: np.ndarray | None
    ) -> Refinement:
        """Refine from the network's estimate.

        From its PCC parameters (n, 2) kappa, phi when it gives them, else from the PCC fit to its
        key points (K, 3).
        """
        if pcc is not None:
            start = pcc_to_kxy(pcc[:, 0], pcc[:, 1])
        else:
            start = start_from_keypoints(keypoints, self.robot)
        return refine_silhouette(masks, self.cameras, self.robot, start, self.cfg)

    def doubtful(self, refinement: Refinement) -> bool:
        """Whether the fit is too poor to trust, bent beyond the arm's reach, or its tip unpinned."""
        return bool(
            refinement.worst_residual_px() > self.max_residual_px
            or np.min(refinement.matched_fraction) < self.min_matched
            or refinement.ran_away
            or refinement.unpinned
        )


class Estimator:
    """Two frames to key points with a trained run.

    Masks, forward pass, decoding, and optionally the refinement on the masks.

    Args:
        mask_fn: ``(images in camera order) -> (C, S, S) bool`` masks.
        backend: forward pass ``(B, C, S, S) bool or float32 masks -> (B, D)``.
        decode: ``(B, D) outputs -> ((B, K, 3) key points, (B, n, 2) pcc or None)``.
        cameras: camera names in input-channel order.
        refiner: refines every estimate (:class:`SilhouetteRefiner`), or None.
        novelty: the run's training poses and threshold
            (:class:`voke.training.novelty.NoveltyModel`), or None.
    """

    def __init__(
        self,
        mask_fn: Callable[[Sequence[np.ndarray]], np.ndarray],
        backend: Callable[[np.ndarray], np.ndarray],
        decode: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]],
        cameras: Sequence[str],
        refiner: SilhouetteRefiner | None = None,
        novelty=None,
    ) -> None:
        self.mask_fn = mask_fn
        self.novelty = novelty
        self.backend = backend
        self.decode = decode
        self.cameras = tuple(cameras)
        self.refiner = refiner

    @classmethod
    def from_run(
        cls,
        run,
        backend="torch",
        threads: int | None = None,
        parallel: bool = True,
        model_file=None,
        refiner: SilhouetteRefiner | None = None,
    ) -> Estimator:
        """The estimator of a loaded run (``voke.training.load_run``).

        Args:
            run: the loaded run.
            backend: a back-end name (:data:`voke.live.backends.BACKENDS`), ``auto`` (timed:
                :mod:`voke.live.backend_choice`) or a built back-end.
            threads: intra-op threads of the back-end.
            parallel: preprocess the cameras in parallel threads.
            model_file: an exported model for the ``torchscript``/``onnx`` back-ends.
            refiner: refines every estimate, or None.
        """
        from voke.live.backend_choice import backend_for_run
        from voke.live.fast_preprocess import PairMasker
        from voke.training.novelty import load_novelty
        from voke.training.targets import tip_index

        forward = backend_for_run(run, backend, threads, model_file)
        masker = PairMasker(
            run.crops, run.preprocess, parallel=parallel, backgrounds=run.backgrounds
        )
        decode = output_decoder(run.codec, run.robot)
        novelty = load_novelty(run.path, tip_index(run.robot))
        return cls(masker, forward, decode, run.cameras, refiner, novelty)

    def masks(self, images: dict[str, np.ndarray] | Sequence[np.ndarray]) -> np.ndarray:
        """(C, S, S) bool masks from ``{camera: image}`` or images in camera order."""
        if isinstance(images, dict):
            missing = [c for c in self.cameras if c not in images]
            if missing:
                raise ValueError(
                    f"expected images of cameras {list(self.cameras)}, got {sorted(images)}"
                )
            images = [images[c] for c in self.cameras]
        return self.mask_fn(images)

    def predict(self, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(C, S, S) masks -> (key points (K, 3), pcc (n, 2) or None)."""
        outputs = self.backend(masks[None])
        keypoints, pcc = self.decode(outputs)
        return keypoints[0], None if pcc is None else pcc[0]

    def estimate(
        self, images: dict[str, np.ndarray] | Sequence[np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The whole path: images -> (key points (K, 3), pcc (n, 2) or None).

        Refined when the estimator has a refiner.
        """
        masks = self.masks(images)
        keypoints, pcc = self.predict(masks)
        if self.refiner is None:
            return keypoints, pcc
        refinement = self.refiner(masks, keypoints, pcc)
        return refinement.keypoints, None if pcc is None else refinement.pcc

    def preprocess_frame(self, frame: StereoFrame) -> np.ndarray:
        """The pipeline's preprocess callable."""
        return self.masks(frame.images)

    def pipeline(self, source: FrameSource, **kwargs) -> Pipeline:
        """A :class:`Pipeline` running this estimator on ``source`` (kwargs: Pipeline's)."""
        missing = [c for c in self.cameras if c not in source.camera_names]
        if missing:
            raise ValueError(
                f"the run expects cameras {list(self.cameras)}, the source has "
                f"{list(source.camera_names)}"
            )
        novelty = None if self.novelty is None else self.novelty.assess
        kwargs.setdefault("novelty", novelty)
        return Pipeline(source, self.preprocess_frame, self.predict, refine=self.refiner, **kwargs)
