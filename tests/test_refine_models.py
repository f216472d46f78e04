"""Shape models of the refinement (voke.refine.models): PCC inside the richer models, stretch,
the tip-end term, and recovery of an arm that is not PCC from synthetic masks."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    import triton  # noqa: F401  (see test_refine.py)

import dataclasses

import cv2
import numpy as np
import pytest
from test_refine import SUPERSAMPLE, cameras_holding, project_to_mask, with_clutter

from voke.config import ConfigError, ShapeModelConfig, config_to_dict, load_config
from voke.refine import (
    RefineConfig,
    ShapeModel,
    backbone_points,
    refine_silhouette,
    start_off_by,
    tube_outline,
)
from voke.shapes.pcc import pcc_forward, pcc_from_kxy, pcc_to_kxy

LINEAR = ShapeModel("linear", 4, variation_prior=1.0)
STRETCHY = ShapeModel("linear", 4, 0.01, (0.97, 1.12), 0.0, tip_end_weight=8.0)
SOFT = ShapeModel("linear", 4, 0.01, lengthening=0.1)  # the soft robot's model, without its sag


def linear_params(model: ShapeModel, kxy, slope, stretch=None) -> np.ndarray:
    """The parameters of mean bending ``kxy`` (n, 2), variation ``slope`` (n, 2), stretch (n,)."""
    coeffs = np.zeros((len(kxy), model.coefficients, 2))
    coeffs[:, 0], coeffs[:, 1] = kxy, slope
    extra = [] if model.stretch is None else np.zeros(len(kxy)) if stretch is None else stretch
    return np.concatenate([coeffs.ravel(), extra])


def test_richer_models_without_variation_or_stretch_are_the_pcc_shape(robot, rig):
    kxy = pcc_to_kxy(np.array([3.0, 2.0, 4.0]), np.array([0.4, 2.5, -1.0]))
    cameras = cameras_holding(kxy, robot, rig)
    s = np.linspace(0, robot.length_m, 17)
    pcc_outline, _ = tube_outline(kxy, robot, cameras, 256, 40)
    for model in (LINEAR, STRETCHY, ShapeModel("quadratic", 6, 1.0)):
        theta = model.start(kxy)
        np.testing.assert_allclose(
            backbone_points(theta, robot, s, model), backbone_points(kxy, robot, s), atol=1e-12
        )
        outline, _ = tube_outline(theta, robot, cameras, 256, 40, model)
        np.testing.assert_allclose(outline, pcc_outline, atol=1e-9)


def test_linear_model_is_constant_curvature_sub_segments_with_midpoint_values(robot):
    kxy, slope = np.array([[2.0, 1.0], [0.0, 3.0], [-1.0, 0.0]]), np.full((3, 2), 1.5)
    theta = linear_params(LINEAR, kxy, slope)
    # the same backbone as a robot of 12 sections with the sub-segments' curvatures
    u = np.array([-0.75, -0.25, 0.25, 0.75])
    sub = (kxy[:, None] + slope[:, None] * u[None, :, None]).reshape(-1, 2)
    fine = dataclasses.replace(
        robot,
        sections_m=tuple(np.repeat(robot.sections_m, 4) / 4),
        keypoints=robot.keypoints,
        motion=dataclasses.replace(
            robot.motion,
            periods_s=tuple(np.repeat(robot.motion.periods_s, 4)),
            max_curvature=tuple(np.repeat(robot.motion.max_curvature, 4)),
        ),
    )
    s = np.linspace(0, robot.length_m, 23)
    np.testing.assert_allclose(
        backbone_points(theta, robot, s, LINEAR), backbone_points(sub, fine, s), atol=1e-12
    )


def test_stretch_moves_material_points_with_their_section_within_bounds(robot):
    kxy = pcc_to_kxy(np.array([3.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.0]))
    stretch = np.array([0.05, 0.0, 0.10])
    theta = linear_params(STRETCHY, kxy, np.zeros((3, 2)), stretch)
    longer = dataclasses.replace(
        robot,
        sections_m=tuple(np.asarray(robot.sections_m) * (1 + stretch)),
        length_m=robot.length_m + float(np.dot(robot.sections_m, stretch)),
    )
    ends = np.cumsum(robot.sections_m)
    np.testing.assert_allclose(
        backbone_points(theta, robot, ends, STRETCHY),
        backbone_points(kxy, longer, np.cumsum(longer.sections_m)),
        atol=1e-12,
    )
    # beyond the bounds the stretch is held at them
    theta[-1] = 0.5
    capped = backbone_points(theta, robot, ends, STRETCHY)[-1]
    theta[-1] = 0.12
    np.testing.assert_allclose(capped, backbone_points(theta, robot, ends, STRETCHY)[-1])
    assert STRETCHY.section_lengths(theta, robot)[-1] == pytest.approx(0.110 * 1.12)


def test_coupled_lengthening_follows_each_sections_mean_bending(robot):
    model = ShapeModel("linear", 4, 0.01, lengthening=0.1)
    kxy = pcc_to_kxy(np.array([5.0, 2.5, 0.0]), np.array([0.3, -1.0, 0.0]))  # full, half, none
    theta = linear_params(model, kxy, np.full((3, 2), 0.5))
    expected = np.asarray(robot.sections_m) * [1.10, 1.05, 1.0]
    np.testing.assert_allclose(model.section_lengths(theta, robot), expected)
    assert model.n_params(3) == 12  # no parameter of its own


def test_gravity_sag_follows_the_simulators_sagging_arm(robot):
    """With ``gravity_sag`` the model's backbone is the simulator's sagging one (its parameters
    the actuated bending, curvature x4 along each section, 10 % lengthening); without, PCC's
    parameters miss the sagging tip by centimetres."""
    from voke.sim.motion import (
        BackboneOptions,
        backbone_frames,
        stretch_arc_lengths,
        stretched_lengths,
    )

    kxy = np.array([[3.0, 2.0], [-1.0, 2.5], [2.0, -3.0]])
    rest, s = np.asarray(robot.sections_m), np.asarray(robot.keypoint_s_m)
    for variation, lengthening, within_mm in ((0.0, 0.0, 0.2), (1.2, 0.1, 1.0)):
        arm = BackboneOptions(variation, gravity_sag=5.0, lengthening=lengthening)
        lengths = stretched_lengths(kxy, rest, robot.motion.max_curvature, lengthening)
        truth = backbone_frames(kxy, lengths, stretch_arc_lengths(s, rest, lengths), arm)
        sagging = ShapeModel("linear", 4, lengthening=lengthening, gravity_sag=5.0)
        theta = linear_params(sagging, kxy, kxy * variation / 2)  # the simulator's profile
        errors_mm = np.linalg.norm(
            backbone_points(theta, robot, s, sagging) - truth[:, :3, 3], axis=1
        )
        assert np.max(errors_mm) * 1e3 < within_mm
        unsagged = dataclasses.replace(sagging, gravity_sag=0.0)
        missed = backbone_points(theta, robot, s, unsagged)[-1] - truth[-1, :3, 3]
        assert np.linalg.norm(missed) > 0.01
    assert ShapeModel(gravity_sag=5.0).n_params(3) == 6  # no parameter of its own
    with pytest.raises(ValueError, match="gravity_sag"):
        ShapeModel(gravity_sag=-1.0)


def test_shape_model_config_loads_and_rejects_bad_values(tmp_path, robot):
    path = tmp_path / "robot.yaml"
    base = config_to_dict(robot)
    import yaml

    base["shape_model"] = {"kind": "linear", "segments": 4, "stretch": [0.97, 1.12]}
    path.write_text(yaml.safe_dump(base))
    loaded = load_config(path, type(robot))
    assert ShapeModel.of(loaded) == ShapeModel("linear", 4, 0.0, (0.97, 1.12), 0.0, 0.0)
    soft = load_config("configs/robots/waxcast-stripes-soft.yaml", type(robot))
    assert ShapeModel.of(soft) == ShapeModel("linear", 4, 0.01, lengthening=0.1, gravity_sag=5.0)
    assert ShapeModel.of(robot) == ShapeModel()
    for bad in (
        {"kind": "cubic"},
        {"stretch": [1.05, 1.2]},
        {"kind": "quadratic", "segments": 2},
        {"stretch": [0.97, 1.1], "lengthening": 0.1},
    ):
        base["shape_model"] = bad
        path.write_text(yaml.safe_dump(base))
        with pytest.raises(ConfigError, match="shape_model"):
            load_config(path, type(robot))
    assert ShapeModelConfig().kind == "pcc"


def varying_frames(kxy, slope, stretch, robot, step_m=0.0005):
    """Backbone frames (M, 4, 4) of an arm whose bending components vary linearly along each
    section (``kxy + slope u``, u from -1 to 1), sections ``1 + stretch`` times their configured
    length, in steps of about ``step_m`` (voke.shapes.pcc, not voke.refine), then the tip cap;
    and the section ends (n, 3)."""
    kappas, phis, lengths = [], [], []
    for k, length in enumerate(np.asarray(robot.sections_m) * (1 + np.asarray(stretch))):
        m = int(np.ceil(length / step_m))
        u = 2 * (np.arange(m) + 0.5) / m - 1
        kappa, phi = pcc_from_kxy(kxy[k] + slope[k] * u[:, None])
        kappas, phis, lengths = [*kappas, *kappa], [*phis, *phi], [*lengths, *[length / m] * m]
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    frames = pcc_forward(np.array(kappas), np.array(phis), np.array(lengths), s)
    cap = robot.length_m - sum(robot.sections_m)
    tip = frames[-1]
    caps = [tip.copy() for _ in range(int(cap / step_m))]
    for d, T in zip(np.linspace(0, cap, len(caps) + 1)[1:], caps):
        T[:3, 3] += d * tip[:3, 2]
    ends = np.searchsorted(
        s, np.cumsum(np.asarray(robot.sections_m) * (1 + np.asarray(stretch))) - 1e-9
    )
    return np.concatenate([frames, np.array(caps)]), frames[ends, :3, 3]


def frames_mask(frames, robot, cam, size: int = 256) -> np.ndarray:
    """(size, size) bool: the tube around ``frames`` rasterised as test_refine's synthetic masks."""
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), 0 * angles], 1) * robot.diameter_m / 2
    rings = np.einsum("mij,rj->mri", frames[:, :3, :3], ring) + frames[:, None, :3, 3]
    fixed = np.round(((project_to_mask(rings, cam, size) + 0.5) * SUPERSAMPLE - 0.5) * 16)
    canvas = np.zeros((size * SUPERSAMPLE, size * SUPERSAMPLE), np.uint8)
    for a, b in zip(fixed[:-1].astype(np.int32), fixed[1:].astype(np.int32)):
        cv2.fillConvexPoly(canvas, cv2.convexHull(np.concatenate([a, b])), 255, shift=4)
    coverage = cv2.resize(canvas / 255.0, (size, size), interpolation=cv2.INTER_AREA)
    return coverage > 0.5


@pytest.fixture(scope="module")
def varying_arm(robot, rig):
    """Two arms whose curvature grows or falls 4-fold along each section (linear in arc length)
    and whose sections are up to 10 % longer than the config says, in proportion to their mean
    curvature (full at 5 1/m): truth, cameras, cluttered masks."""
    rng = np.random.default_rng(4)
    cases = []
    for _ in range(2):
        kxy = pcc_to_kxy(rng.uniform(1.5, 3.5, 3), rng.uniform(-np.pi, np.pi, 3))
        slope = kxy * 0.6 * rng.choice([-1, 1], (3, 1))  # from 0.4 to 1.6 times the mean
        stretch = 0.1 * np.minimum(1.0, np.linalg.norm(kxy, axis=1) / 5.0)
        frames, truth = varying_frames(kxy, slope, stretch, robot)
        cameras = cameras_holding(kxy, robot, rig, margin=0.3)
        masks = np.stack(
            [with_clutter(frames_mask(frames, robot, cam), cam, rng) for cam in cameras]
        )
        cases.append((kxy, truth, cameras, masks, start_off_by(kxy, robot, 0.015, rng)))
    return cases


def test_richer_model_follows_an_arm_that_pcc_cannot(robot, varying_arm):
    errors = {"pcc": [], "soft": []}
    for _, truth, cameras, masks, start in varying_arm:
        for name, model in (("pcc", ShapeModel()), ("soft", SOFT)):
            refined = refine_silhouette(masks, cameras, robot, start, model=model)
            errors[name].append(np.linalg.norm(refined.keypoints[-1] - truth[-1]) * 1e3)
            assert refined.params.shape == (model.n_params(3),)
    assert max(errors["soft"]) < 1.0, errors
    assert min(errors["pcc"]) > 2 * max(errors["soft"]), errors


def test_a_run_away_fit_with_the_richer_model_is_flagged(robot, varying_arm):
    from voke.config import LiveConfig
    from voke.live.pipeline import SilhouetteRefiner

    live = LiveConfig()
    kxy, truth, cameras, masks, _ = varying_arm[0]
    soft_robot = dataclasses.replace(
        robot, shape_model=ShapeModelConfig("linear", 4, 0.01, lengthening=0.1)
    )
    refiner = SilhouetteRefiner(
        cameras, soft_robot, RefineConfig(), live.refine_max_residual_px,
        live.refine_min_matched,
    )  # fmt: skip
    far = start_off_by(kxy, robot, 0.080, np.random.default_rng(0))
    refined = refiner(masks, None, np.stack(pcc_from_kxy(far), axis=-1))
    error_mm = np.linalg.norm(refined.keypoints[-1] - truth[-1]) * 1e3
    assert refined.model == ShapeModel.of(soft_robot)
    assert error_mm <= 5 or refiner.doubtful(refined)


def test_chain_rule_jacobian_matches_re_projection(robot, rig):
    """The richer models' outline Jacobian (through the backbone, the outline moving with its
    cross-sections) against re-projecting the outline for each parameter changed."""
    from voke.refine import pack_cameras
    from voke.refine.tube import normal_jacobian, outline_normals, outline_samples

    kxy = pcc_to_kxy(np.array([3.0, 2.0, 4.0]), np.array([0.4, 2.5, -1.0]))
    cameras = cameras_holding(kxy, robot, rig)
    cams, s = pack_cameras(cameras, 256), outline_samples(robot, 40)
    for model in (SOFT, STRETCHY, dataclasses.replace(SOFT, gravity_sag=5.0)):
        theta = linear_params(model, kxy, np.array([[1.5, -1.0], [0.5, 2.0], [-2.0, 0.0]]))
        if model.stretch is not None:
            theta[-3:] = [0.02, 0.05, 0.0]
        outline, axis = tube_outline(theta, robot, cameras, 256, 40, model)
        normals = np.zeros_like(outline)
        outline_normals(outline, axis, normals)
        J = np.zeros((2, 40, 2, len(theta) + 2))
        no_end = np.zeros((2, 2))
        normal_jacobian(model.pack(robot, s), theta, s, robot.diameter_m / 2, cams, outline,
                        normals, True, J, no_end, no_end, np.zeros((2, len(theta) + 2)), False)  # fmt: skip
        for k in range(len(theta)):
            h = 1e-5 * np.eye(len(theta))[k]
            plus, _ = tube_outline(theta + h, robot, cameras, 256, 40, model)
            minus, _ = tube_outline(theta - h, robot, cameras, 256, 40, model)
            along = np.sum((plus - minus) * normals, axis=-1) / 2e-5  # (C, N, 2), px per unit
            np.testing.assert_allclose(J[..., k], along, atol=0.02 * np.abs(along).max() + 1e-9)
        assert np.all(J[0, :, :, len(theta)] == 1.0) and np.all(J[1, :, :, len(theta)] == 0.0)


def test_bend_ratio_is_the_largest_sub_segment_curvature_over_the_sections_max(robot):
    kxy = np.array([[4.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    slope = np.array([[2.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    theta = linear_params(LINEAR, kxy, slope)
    # section 0's last sub-segment (u = 0.75) bends 4 + 0.75 * 2 = 5.5 1/m
    assert LINEAR.bend_ratio(theta, robot) == pytest.approx(5.5 / robot.motion.max_curvature[0])
    assert ShapeModel().bend_ratio(kxy.ravel(), robot) == pytest.approx(4.0 / 5.0)


def test_tip_spread_grows_where_the_masks_do_not_see_the_tip(robot, rig):
    """Gauss-Newton's tip spread: small with the whole outline seen by both cameras, larger
    with the distal third of one camera's outline unmatched, several times the flag's threshold
    with one camera alone."""
    from voke.refine import MAX_TIP_SPREAD_MM, pack_cameras
    from voke.refine.solve import tip_spread
    from voke.refine.tube import normal_jacobian, outline_normals, outline_samples

    kxy = pcc_to_kxy(np.array([3.0, 2.0, 4.0]), np.array([0.4, 2.5, -1.0]))
    cameras = cameras_holding(kxy, robot, rig)
    cams, s = pack_cameras(cameras, 256), outline_samples(robot, 64)

    def spread_mm(model, weights):
        theta, shape = model.start(kxy), model.pack(robot, s)
        outline, axis = tube_outline(theta, robot, cameras, 256, 64, model)
        normals = np.zeros_like(outline)
        outline_normals(outline, axis, normals)
        J, no_end = np.zeros((2, 64, 2, len(theta) + 2)), np.zeros((2, 2))
        normal_jacobian(shape, theta, s, robot.diameter_m / 2, cams, outline, normals, True, J,
                        no_end, no_end, np.zeros((2, len(theta) + 2)), False)  # fmt: skip
        return 1e3 * tip_spread(shape, theta, J, weights, float(robot.keypoint_s_m[-1]))

    seen = np.ones((2, 64, 2))
    distal_hidden = seen.copy()
    distal_hidden[0, 43:] = 0.0
    one_camera = seen.copy()
    one_camera[1] = 0.0
    for model in (ShapeModel(), dataclasses.replace(SOFT, gravity_sag=5.0)):
        both, hidden = spread_mm(model, seen), spread_mm(model, distal_hidden)
        assert both < MAX_TIP_SPREAD_MM / 2 and hidden > 1.5 * both, (both, hidden)
        assert spread_mm(model, one_camera) > 4 * MAX_TIP_SPREAD_MM


def test_fits_that_run_away_bend_beyond_the_arm_and_are_flagged(robot, varying_arm):
    """From starts 10-80 mm off, fitted without the coarse-to-fine restart: every fit off by
    more than 5 mm is doubtful; the good ones stay within the arm's bending (bend ratio below
    MAX_BEND_RATIO) and are not flagged. With the restart the runaways are good fits."""
    from voke.config import LiveConfig
    from voke.live.pipeline import SilhouetteRefiner
    from voke.refine import MAX_BEND_RATIO

    live = LiveConfig()
    soft_robot = dataclasses.replace(
        robot, shape_model=ShapeModelConfig("linear", 4, 0.01, lengthening=0.1)
    )
    rng = np.random.default_rng(3)
    outcomes, restarted_mm = [], []
    for kxy, truth, cameras, masks, _ in varying_arm:
        thresholds = (live.refine_max_residual_px, live.refine_min_matched)
        refiner, restarting = (
            SilhouetteRefiner(cameras, soft_robot, RefineConfig(coarse_to_fine=c), *thresholds)
            for c in (False, True)
        )
        for offset_m in (0.010, 0.040, 0.060, 0.080, 0.080, 0.080):
            start = np.stack(pcc_from_kxy(start_off_by(kxy, robot, offset_m, rng)), axis=-1)
            refined = refiner(masks, None, start)
            error_mm = np.linalg.norm(refined.keypoints[-1] - truth[-1]) * 1e3
            outcomes.append((error_mm, refined.bend_ratio, refiner.doubtful(refined)))
            if refined.ran_away:
                again = restarting(masks, None, start)
                restarted_mm.append(np.linalg.norm(again.keypoints[-1] - truth[-1]) * 1e3)
    bad = [o for o in outcomes if o[0] > 5]
    good = [o for o in outcomes if o[0] <= 5]
    # (one of them, 20 mm off, fits the outline well: residual and matched share let it through)
    assert bad and good, outcomes
    assert all(flagged for _, _, flagged in bad), outcomes
    assert all(ratio < MAX_BEND_RATIO and not flagged for _, ratio, flagged in good), outcomes
    assert restarted_mm and max(restarted_mm) < 1.0, restarted_mm


def test_soft_model_follows_the_simulators_soft_arm_through_the_mask_pipeline(robot, rig, board):
    """Rendered frames of the issue's arm (curvature x4 along each section, sag, sections up to
    10 % longer when bent), the paper's mask pipeline, starts 10 mm off at the tip: the soft
    robot's model against PCC (README, "Shape models of the refinement")."""
    from voke.config import PreprocessConfig, load_robot
    from voke.preprocess import crop_around, preprocess_image
    from voke.refine import CameraGeometry, rig_cameras
    from voke.sim.motion import BackboneOptions
    from voke.sim.rig import SimOptions, SimRig

    soft = load_robot("configs/robots/waxcast-stripes-soft.yaml")
    arm = BackboneOptions(curvature_variation=1.2, gravity_sag=5.0, lengthening=0.1)
    with SimRig(robot, rig, board, SimOptions(backbone=arm)) as sim:
        frames = [sim.render(t, silhouettes=True) for t in (0.0, 200 / 11, 400 / 11)]
    crops = [
        crop_around(np.any([f.silhouettes[c] for f in frames], axis=0), 0.1)
        for c in rig.camera_names
    ]
    cameras = [
        CameraGeometry(cam.intrinsics, cam.T_base_cam, crop)
        for cam, crop in zip(rig_cameras(rig, rig.camera_names), crops)
    ]
    rng = np.random.default_rng(0)
    errors = {"pcc": [], "soft": []}
    for frame in frames:
        masks = np.stack(
            [
                preprocess_image(frame.images[c], crop, PreprocessConfig())
                for c, crop in zip(rig.camera_names, crops)
            ]
        )
        start = start_off_by(pcc_to_kxy(frame.kappa, frame.phi), robot, 0.010, rng)
        for name, fitted in (("pcc", robot), ("soft", soft)):
            refined = refine_silhouette(masks, cameras, fitted, start)
            errors[name].append(np.linalg.norm(refined.keypoints[-1] - frame.keypoints[-1]) * 1e3)
    assert np.mean(errors["soft"]) <= 1.5 and np.max(errors["soft"]) <= 3.0, errors
    assert np.mean(errors["pcc"]) > 3 * np.mean(errors["soft"]), errors
