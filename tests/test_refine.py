"""Silhouette refinement (voke.refine): kinematics, outline, recovery of known shapes from
synthetic masks (with a tag-board blob and speckle) and from the simulated rig's rendered frames
through the real mask pipeline."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import cv2
import numpy as np
import pytest

from voke.geometry import invert_T
from voke.preprocess import crop_around, preprocess_image
from voke.refine import (
    CameraGeometry,
    RefineConfig,
    backbone_points,
    refine_silhouette,
    rig_cameras,
    start_from_keypoints,
    start_off_by,
    tube_outline,
)
from voke.shapes.pcc import fit_pcc_points, pcc_forward, pcc_from_kxy, pcc_to_kxy

# --------------------------------------------------------------------------------------------
# Synthetic masks: the tube rasterised independently of voke.refine (OpenCV's projection of
# dense rings, filled pairwise as convex hulls, area-averaged from 8x supersampling)
# --------------------------------------------------------------------------------------------

SUPERSAMPLE = 8


def tube_frames(kxy: np.ndarray, robot, step_m: float = 0.0005) -> np.ndarray:
    """Backbone frames (M, 4, 4) every ``step_m`` along the sections, then straight along the
    tip's tangent over the tip cap."""
    kappa, phi = pcc_from_kxy(kxy)
    sections = float(sum(robot.sections_m))
    s = np.linspace(0, sections, int(sections / step_m) + 1)
    frames = pcc_forward(kappa, phi, np.asarray(robot.sections_m), s)
    cap = robot.length_m - sections
    extra = []
    for d in np.linspace(0, cap, max(2, int(cap / step_m) + 1))[1:]:
        T = frames[-1].copy()
        T[:3, 3] += d * frames[-1][:3, 2]
        extra.append(T)
    return np.concatenate([frames, np.array(extra).reshape(-1, 4, 4)])


def project_to_image(points: np.ndarray, cam: CameraGeometry) -> np.ndarray:
    """Base-frame points (..., 3) -> image pixels (..., 2) with OpenCV's projection."""
    T_cam_base = invert_T(cam.T_base_cam)
    rvec, _ = cv2.Rodrigues(T_cam_base[:3, :3])
    intr = cam.intrinsics
    uv, _ = cv2.projectPoints(
        points.reshape(-1, 3), rvec, T_cam_base[:3, 3], intr.K, intr.dist_array
    )
    return uv.reshape(points.shape[:-1] + (2,))


def project_to_mask(points: np.ndarray, cam: CameraGeometry, size: int) -> np.ndarray:
    """Base-frame points (..., 3) -> mask pixels (..., 2) through the camera's crop box."""
    crop = cam.resolved_crop()
    return (project_to_image(points, cam) - [crop.x, crop.y] + 0.5) * size / crop.size - 0.5


def synthetic_mask(kxy: np.ndarray, robot, cam: CameraGeometry, size: int = 256) -> np.ndarray:
    """(size, size) bool: pixels more than half covered by the tube."""
    frames = tube_frames(kxy, robot)
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), 0 * angles], 1) * robot.diameter_m / 2
    rings = np.einsum("mij,rj->mri", frames[:, :3, :3], ring) + frames[:, None, :3, 3]
    fine = (project_to_mask(rings, cam, size) + 0.5) * SUPERSAMPLE - 0.5
    fixed = np.round(fine * 16).astype(np.int32)  # 4 fractional bits
    canvas = np.zeros((size * SUPERSAMPLE, size * SUPERSAMPLE), np.uint8)
    for a, b in zip(fixed[:-1], fixed[1:]):
        cv2.fillConvexPoly(canvas, cv2.convexHull(np.concatenate([a, b])), 255, shift=4)
    coverage = cv2.resize(
        canvas.astype(np.float32) / 255, (size, size), interpolation=cv2.INTER_AREA
    )
    return coverage > 0.5


def board_blob(cam: CameraGeometry, size: int, half_m: float = 0.06) -> np.ndarray:
    """(size, size) bool: the tag board's square around the base, as the mask pipeline keeps
    it (one blob merged with the robot's lower part)."""
    corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * half_m
    canvas = np.zeros((size, size), np.uint8)
    polygon = np.round(project_to_mask(corners, cam, size)).astype(np.int32)
    cv2.fillConvexPoly(canvas, polygon, 1)
    return canvas > 0


def with_clutter(mask: np.ndarray, cam: CameraGeometry, rng, flip_fraction: float = 0.003):
    """The mask with the board blob added and a random ``flip_fraction`` of pixels flipped."""
    return (mask | board_blob(cam, mask.shape[0])) ^ (rng.random(mask.shape) < flip_fraction)


def cameras_holding(kxy: np.ndarray, robot, rig, margin: float = 0.15):
    """The simulated rig's cameras with crop boxes that hold the whole tube plus a margin."""
    cameras = rig_cameras(rig, rig.camera_names)
    frames = tube_frames(kxy, robot, 0.002)
    out = []
    for cam in cameras:
        intr = cam.intrinsics
        uv = np.round(project_to_image(frames[:, :3, 3], cam)).astype(int)
        uv = np.clip(uv, 0, [intr.width - 1, intr.height - 1])
        region = np.zeros((intr.height, intr.width), bool)
        region[uv[:, 1], uv[:, 0]] = True
        # the tube's radius: grow the backbone's bounding box by a margin that covers it
        out.append(CameraGeometry(intr, cam.T_base_cam, crop_around(region, margin + 0.1)))
    return out


def tip_error_mm(refined, truth_keypoints: np.ndarray) -> float:
    return float(np.linalg.norm(refined.keypoints[-1] - truth_keypoints[-1]) * 1e3)


# --------------------------------------------------------------------------------------------
# Kinematics and outline
# --------------------------------------------------------------------------------------------


def test_backbone_matches_pcc_forward_and_runs_straight_over_the_tip_cap(robot):
    rng = np.random.default_rng(3)
    lengths = np.asarray(robot.sections_m)
    for kxy in [np.zeros((3, 2)), rng.uniform(-5, 5, (3, 2)), [[1e-9, 0], [0, 4], [3, -3]]]:
        kxy = np.asarray(kxy, dtype=float)
        s = np.linspace(0, lengths.sum(), 23)
        expected = pcc_forward(*pcc_from_kxy(kxy), lengths, s)
        np.testing.assert_allclose(backbone_points(kxy, robot, s), expected[:, :3, 3], atol=1e-12)
        beyond = backbone_points(kxy, robot, [robot.length_m])[0]
        tip = expected[-1]
        cap = robot.length_m - lengths.sum()
        np.testing.assert_allclose(beyond, tip[:3, 3] + cap * tip[:3, 2], atol=1e-12)


def test_outline_lies_on_the_edge_of_an_independently_rasterised_tube(robot, rig):
    kxy = pcc_to_kxy(np.array([3.0, 2.0, 4.0]), np.array([0.4, 2.5, -1.0]))
    cameras = cameras_holding(kxy, robot, rig)
    size = 512
    outline, axis = tube_outline(kxy, robot, cameras, size, n_samples=40)
    for c, cam in enumerate(cameras):
        mask = synthetic_mask(kxy, robot, cam, size).astype(np.uint8)
        edge = mask - cv2.erode(mask, np.ones((3, 3), np.uint8))
        dist_to_edge = cv2.distanceTransform(1 - edge, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        # skip the two cross-sections at each end (the tube's flat end faces)
        points = np.round(outline[c, 2:-2].reshape(-1, 2)).astype(int)
        assert np.all((points >= 0) & (points < size))
        assert np.max(dist_to_edge[points[:, 1], points[:, 0]]) <= 1.5
        # the backbone's projection lies inside, away from the edge
        inside = np.round(axis[c, 2:-2]).astype(int)
        assert np.all(mask[inside[:, 1], inside[:, 0]] == 1)


def test_start_from_keypoints_is_close_to_the_least_squares_pcc_fit(robot):
    rng = np.random.default_rng(8)
    s, lengths = np.asarray(robot.keypoint_s_m), np.asarray(robot.sections_m)
    for _ in range(5):
        kxy = pcc_to_kxy(rng.uniform(0.0, 5.0, 3), rng.uniform(-np.pi, np.pi, 3))
        exact = backbone_points(kxy, robot, s)
        np.testing.assert_allclose(start_from_keypoints(exact, robot), kxy, atol=1e-6)
        noisy = exact + rng.normal(0, 0.010, exact.shape)  # a network's error
        least_squares = pcc_to_kxy(*fit_pcc_points(noisy, lengths, s=s))
        start = start_from_keypoints(noisy, robot)
        difference = backbone_points(start, robot, s) - backbone_points(least_squares, robot, s)
        assert np.max(np.abs(difference)) < 1e-3


# --------------------------------------------------------------------------------------------
# Recovery
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic_cases(robot, rig):
    """Five random shapes: cameras, clean masks and cluttered masks at 256 px."""
    rng = np.random.default_rng(11)
    cases = []
    for _ in range(5):
        kxy = pcc_to_kxy(rng.uniform(0.5, 4.5, 3), rng.uniform(-np.pi, np.pi, 3))
        cameras = cameras_holding(kxy, robot, rig)
        clean = np.stack([synthetic_mask(kxy, robot, cam) for cam in cameras])
        cluttered = np.stack([with_clutter(m, cam, rng) for m, cam in zip(clean, cameras)])
        cases.append((kxy, cameras, clean, cluttered, start_off_by(kxy, robot, 0.010, rng)))
    return cases


def test_recovers_known_shapes_from_10_mm_off_despite_blob_and_speckle(robot, synthetic_cases):
    """The 256 px masks' pixels are 1.8 mm wide here; every shape's tip is recovered within
    0.1 mm (measured 0.010 to 0.048 mm)."""
    s = np.asarray(robot.keypoint_s_m)
    errors = []
    for kxy, cameras, clean, cluttered, start in synthetic_cases:
        truth = backbone_points(kxy, robot, s)
        assert np.linalg.norm(backbone_points(start, robot, s)[-1] - truth[-1]) >= 0.010
        refined = refine_silhouette(cluttered, cameras, robot, start)
        from_clean = refine_silhouette(clean, cameras, robot, start)
        errors.append(tip_error_mm(refined, truth))
        # the blob and the speckle move the result by less than the quantisation error
        assert np.max(np.abs(refined.keypoints - from_clean.keypoints)) < 0.15e-3
        assert refined.converged
        assert np.all(refined.residual_px < 1.0)  # image pixels
        assert np.all(refined.matched_fraction > 0.7)
    assert np.max(errors) <= 0.1, errors


def test_the_pixel_labels_recover_what_the_blurred_edge_misses(robot, synthetic_cases):
    """The nearly straight shape: its edges run almost along the pixel grid, where the blurred
    mask's 0.5 level is off the true edge by a sawtooth that does not average out (0.24 mm at
    the tip); the pixel labels put the edge between the pixel centres (0.05 mm)."""
    kxy, cameras, _, cluttered, start = synthetic_cases[1]
    truth = backbone_points(kxy, robot, np.asarray(robot.keypoint_s_m))
    edges_only = refine_silhouette(
        cluttered, cameras, robot, start, RefineConfig(label_iterations=0)
    )
    with_labels = refine_silhouette(cluttered, cameras, robot, start)
    assert tip_error_mm(edges_only, truth) > 0.15
    assert tip_error_mm(with_labels, truth) <= 0.1


def test_a_shape_that_does_not_fit_shows_in_the_residuals(robot, rig):
    rng = np.random.default_rng(4)
    kxy = pcc_to_kxy(np.array([4.5, 4.5, 4.5]), np.array([0.5, 0.5, 0.5]))  # a strong bend
    cameras = cameras_holding(kxy, robot, rig)
    masks = np.stack([with_clutter(synthetic_mask(kxy, robot, c), c, rng) for c in cameras])
    good = refine_silhouette(masks, cameras, robot, kxy)
    # one step from a straight robot cannot reach the bent one's outline
    wrong = refine_silhouette(
        masks, cameras, robot, np.zeros((3, 2)), RefineConfig(max_iterations=1)
    )
    assert good.worst_residual_px() < 1.0 and np.min(good.matched_fraction) > 0.8
    assert np.min(wrong.matched_fraction) < 0.5
    empty = refine_silhouette(np.zeros_like(masks), cameras, robot, kxy)
    assert np.all(empty.matched_fraction == 0) and np.all(np.isinf(empty.residual_px))


def test_refines_the_simulated_rigs_frames_through_the_mask_pipeline(robot, rig, sim_rig):
    """Rendered images, the paper's mask pipeline (a dilated, scalloped outline and the tag
    board merged with the robot's base), a start 10 mm off at the tip."""
    from voke.config import PreprocessConfig

    rng = np.random.default_rng(2)
    frames = [sim_rig.render(t, silhouettes=True) for t in (3.0, 21.0, 44.0)]
    crops = [
        crop_around(np.any([f.silhouettes[c] for f in frames], axis=0), 0.1)
        for c in rig.camera_names
    ]
    cameras = [
        CameraGeometry(cam.intrinsics, cam.T_base_cam, crop)
        for cam, crop in zip(rig_cameras(rig, rig.camera_names), crops)
    ]
    errors = []
    for frame in frames:
        masks = np.stack(
            [
                preprocess_image(frame.images[c], crop, PreprocessConfig())
                for c, crop in zip(rig.camera_names, crops)
            ]
        )
        start = start_off_by(pcc_to_kxy(frame.kappa, frame.phi), robot, 0.010, rng)
        refined = refine_silhouette(masks, cameras, robot, start)
        errors.append(tip_error_mm(refined, frame.keypoints))
        # the mask's edge lies outside the robot (the adaptive threshold's dark rim)
        assert np.all(refined.edge_offset_px > 3)
    assert np.mean(errors) <= 1.5, errors
    assert np.max(errors) <= 3.0, errors


def test_checks_its_inputs(robot, rig):
    cameras = rig_cameras(rig, rig.camera_names)
    masks = np.zeros((2, 64, 64), bool)
    with pytest.raises(ValueError, match="one camera per mask"):
        refine_silhouette(masks, cameras[:1], robot, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="kxy0"):
        refine_silhouette(masks, cameras, robot, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="loss_scale_px"):
        RefineConfig(loss_scale_px=20.0)
    with pytest.raises(ValueError, match="label_scale_px"):
        RefineConfig(label_scale_px=0.0)
    real = rig.cameras[0]
    from dataclasses import replace

    no_pose = replace(rig, cameras=(replace(real, sim_pose=None),))
    with pytest.raises(ValueError, match="no pose"):
        rig_cameras(no_pose, [real.name])
    assert rig_cameras(no_pose, [real.name], {real.name: np.eye(4)})[0].T_base_cam[0, 0] == 1


# --------------------------------------------------------------------------------------------
# voke evaluate --refine silhouette
# --------------------------------------------------------------------------------------------


def test_evaluate_scores_raw_and_refined_estimates_side_by_side(
    tmp_path, tmp_path_factory, sim_dataset, capsys
):
    import json

    from test_train import mask_cache_dir, tiny_run

    from voke.cli import main
    from voke.data.dataset import read_dataset
    from voke.evaluate import evaluate_run, refine_cameras
    from voke.training import load_run

    run_dir = tiny_run(tmp_path_factory, sim_dataset)
    cache = mask_cache_dir(tmp_path_factory)
    report = evaluate_run(
        run_dir,
        split="val",
        out_dir=tmp_path / "ev",
        cache_dir=cache,
        progress=False,
        refine="silhouette",
    )
    raw_tip, refined_tip = report.tip_stats(), report.tip_stats(refined=True)
    assert refined_tip.n == raw_tip.n == len(report.frames)
    # the tiny run is a rough network; the refinement pulls its estimates onto the masks
    assert refined_tip.mean_mm < raw_tip.mean_mm
    assert report.refine_residual_px.shape == (len(report.frames), 2)

    # one frame by hand: the same masks, start and cameras give the same refined key points
    run, dataset = load_run(run_dir), read_dataset(sim_dataset)
    index = int(np.flatnonzero(dataset.frame == report.frames[0])[0])
    masks = run.masks([dataset.load_image(c, index) for c in run.cameras])
    start = start_from_keypoints(report.predicted[0], run.robot)
    by_hand = refine_silhouette(masks, refine_cameras(run, dataset), run.robot, start)
    np.testing.assert_allclose(report.refined[0], by_hand.keypoints, atol=1e-9)

    out = tmp_path / "ev"
    assert "refined (silhouette): tip mean" in (out / "report.md").read_text()
    rows = (out / "report.csv").read_text().splitlines()
    assert sum(r.startswith("val-refined,") for r in rows) == 3
    header = (out / "predictions.csv").read_text().splitlines()[0].split(",")
    assert "p3_z_refined" in header and "residual_px_1" in header

    args = ["evaluate", "--run", str(run_dir), "--split", "val", "--out", str(tmp_path / "cli")]
    assert main([*args, "--cache-dir", str(cache), "--refine", "silhouette", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["refine"] == "silhouette"
    tip = next(k for k in data["refined_keypoints"] if k["name"] == "p3")
    assert tip["mean_mm"] == pytest.approx(refined_tip.mean_mm)


# --------------------------------------------------------------------------------------------
# The live path: voke live --refine silhouette
# --------------------------------------------------------------------------------------------


class ListSource:
    """A frame source handing out prepared frame pairs, then None."""

    camera_names = ("cam0", "cam1")

    def __init__(self, frames) -> None:
        self.frames = list(frames)

    def read(self):
        return self.frames.pop(0) if self.frames else None

    def close(self) -> None:
        """Nothing to release."""


def test_live_pipeline_carries_raw_and_refined_estimates_and_flags_doubtful_ones(
    robot, synthetic_cases, tmp_path
):
    import csv

    from voke.live.pipeline import Pipeline, SilhouetteRefiner
    from voke.live.sinks import CsvSink, estimate_message
    from voke.sources import GroundTruth, StereoFrame

    kxy, cameras, _, cluttered, start = synthetic_cases[1]
    s = np.asarray(robot.keypoint_s_m)
    truth = backbone_points(kxy, robot, s)
    network = backbone_points(start, robot, s)  # the "network" is 10 mm off at the tip
    masks_by_seq = {0: cluttered, 1: cluttered, 2: np.zeros_like(cluttered)}  # 2: robot gone
    frames = [StereoFrame(seq, {}, {}, 0.0, truth=GroundTruth(keypoints=truth)) for seq in range(3)]
    collected = []

    class Collect:
        name = "collect"

        def send(self, estimate):
            collected.append(estimate)

        def close(self):
            """Nothing to release."""

    refiner = SilhouetteRefiner(cameras, robot, max_residual_px=3.0, min_matched=0.5)
    recorder = CsvSink(tmp_path / "live.csv", robot.keypoint_names)
    pipeline = Pipeline(
        ListSource(frames),
        lambda frame: masks_by_seq[frame.seq],
        lambda masks: (network, None),
        sinks=[Collect(), recorder],
        refine=refiner,
        lossless=True,
    )
    stats = pipeline.run()
    assert [e.seq for e in collected] == [0, 1, 2]
    good, lost = collected[0], collected[2]
    np.testing.assert_array_equal(good.raw_keypoints, network)
    assert np.linalg.norm(good.keypoints[-1] - truth[-1]) < 0.5e-3  # from 10 mm
    assert not good.doubtful and lost.doubtful
    assert good.stage_ms["refine"] > 0 and stats.stage_ms["refine"] > 0

    message = estimate_message(good)
    assert message["raw_keypoints"] == network.tolist()
    assert len(message["residual_px"]) == 2 and message["doubtful"] is False
    assert estimate_message(lost)["doubtful"] is True
    with open(tmp_path / "live.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["doubtful"] for r in rows] == ["0", "0", "1"]
    assert float(rows[0]["raw_p3_z"]) == network[-1, 2]
    assert float(rows[0]["p3_z"]) == pytest.approx(good.keypoints[-1, 2], abs=1e-12)
    assert float(rows[0]["error_p3_mm"]) < 0.5


def test_live_refiner_takes_poses_from_a_reference_file(tmp_path, robot, rig, board):
    """A saved reference's poses win over the rig's simulated ones."""
    from types import SimpleNamespace

    from voke.config import LiveConfig
    from voke.live.session import live_refiner
    from voke.reference import (
        Reference,
        ReferenceBoard,
        make_camera_reference,
        now_iso,
        save_reference,
    )

    simulated = rig_cameras(rig, rig.camera_names)
    moved = simulated[0].T_base_cam.copy()
    moved[:3, 3] += [0.002, 0.0, 0.0]
    cams = tuple(
        make_camera_reference(
            name,
            T,
            rms_px=0.1,
            tag_corners_px={0: np.zeros((4, 2))},
            image_size=(640, 480),
            n_frames=1,
            time=now_iso(),
            snapshot=f"{name}.png",
        )
        for name, T in (("cam0", moved), ("cam1", simulated[1].T_base_cam))
    )
    path = tmp_path / "reference.yaml"
    save_reference(path, Reference("voke-reference/1", rig.name, ReferenceBoard.of(board), cams))
    run = SimpleNamespace(rig=rig, cameras=rig.camera_names, robot=robot, path=tmp_path)
    live = LiveConfig(refine="silhouette", refine_max_residual_px=2.5)
    refiner = live_refiner(run, live, rig, path)
    np.testing.assert_allclose(refiner.cameras[0].T_base_cam, moved, atol=1e-12)
    assert refiner.max_residual_px == 2.5
    from_sim = live_refiner(run, live, rig, None)
    np.testing.assert_allclose(from_sim.cameras[0].T_base_cam, simulated[0].T_base_cam)


def test_voke_bench_times_the_refinement_alone_and_end_to_end(capsys):
    import json

    from voke.bench import format_bench
    from voke.cli import main

    assert main(["bench", "--json", "--repeats", "5", "--backends", "torch"]) == 0
    result = json.loads(capsys.readouterr().out)
    for name in ("refine_ms", "end_to_end_refined_ms"):
        assert 0 < result[name]["median"] <= result[name]["p90"]
    text = format_bench(result)
    assert "refinement of a pair's masks" in text and "end to end with the refinement" in text


# --------------------------------------------------------------------------------------------
# The web app's live view
# --------------------------------------------------------------------------------------------


def test_live_view_draws_the_refined_estimate_with_the_raw_one_on_a_toggle(robot, rig, board):
    import time

    import viser

    from voke.live.pipeline import Estimate
    from voke.refine import Refinement
    from voke_align.app.live_view import LivePanel, ViserViewSink
    from voke_align.app.scene import RigScene

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        cameras = rig_cameras(rig, rig.camera_names)
        intrinsics = {name: c.intrinsics for name, c in zip(rig.camera_names, cameras)}
        scene = RigScene(server.scene, robot, board, intrinsics)
        panel = LivePanel(server.gui, rig.camera_names, on_back=lambda client: None)
        sink = ViserViewSink(scene, panel, robot, rig.camera_names, max_rate_hz=1000)
        kxy = pcc_to_kxy(np.array([2.0, 3.0, 1.0]), np.array([0.2, 1.0, -2.0]))
        refined = backbone_points(kxy, robot, np.asarray(robot.keypoint_s_m))
        raw = refined + 0.01

        def estimate(seq, doubtful):
            fit = Refinement(
                *pcc_from_kxy(kxy), refined, np.array([0.8, 1.3]), np.array([0.9, 0.75]),
                np.array([9.0, 8.0]), 7, True,
            )  # fmt: skip
            now = time.time()
            return Estimate(seq, now - 0.01, now, refined, None, raw_keypoints=raw,
                            refinement=fit, doubtful=doubtful)  # fmt: skip

        sink.send(estimate(0, doubtful=False))
        assert np.allclose(scene.estimate_points.points, refined, atol=1e-6)  # refined: red
        assert panel.show_raw.visible and not sink.raw_points.visible  # raw: off by default
        text = panel.refinement.content
        assert "cam0 0.80 px (90% of the outline matched)" in text and "Doubtful" not in text
        panel.show_raw.value = True
        time.sleep(0.002)
        sink.send(estimate(1, doubtful=True))
        assert sink.raw_points.visible
        assert np.allclose(sink.raw_points.points, raw, atol=1e-6)
        assert "Doubtful estimate" in panel.refinement.content
        sink.close()
        assert not sink.raw_points.visible
    finally:
        server.stop()
