"""The training recipe's parts: schedule, metric loss, weight average, precision, shuffled split."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from voke.benchmarks.search import read_variants, results_markdown, variant_config
from voke.config import ConfigError, TrainConfig
from voke.training import recipe
from voke.training.splits import block_split, resolve_split, shuffled_split


def _factors(cfg: TrainConfig, steps_per_epoch: int) -> np.ndarray:
    f = recipe.lr_factor(cfg, steps_per_epoch)
    return np.array([f(step) for step in range(cfg.max_epochs * steps_per_epoch)])


def test_cosine_schedule_warms_up_then_ends_at_zero_with_the_last_step():
    cfg = TrainConfig(lr_schedule="cosine", warmup_epochs=2, max_epochs=10)
    factors = _factors(cfg, steps_per_epoch=5)
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)
    assert np.all(np.diff(factors[:10]) > 0)  # linear warm-up
    assert np.all(np.diff(factors[10:]) < 0)  # then only down
    assert factors[-1] < 0.002 and recipe.lr_factor(cfg, 5)(50) == pytest.approx(0.0)
    # halfway through the decay the factor is one half
    assert recipe.lr_factor(cfg, 5)(10 + 20) == pytest.approx(0.5)


def test_step_schedule_halves_every_n_epochs():
    cfg = TrainConfig(lr_schedule="step", lr_halve_every_epochs=3, max_epochs=9)
    factors = _factors(cfg, steps_per_epoch=4)
    assert set(factors[:12]) == {1.0} and set(factors[12:24]) == {0.5}
    assert set(factors[24:]) == {0.25}


def test_keypoint_mm_loss_is_the_mean_euclidean_error_in_millimetres():
    rng = np.random.default_rng(0)
    std = np.array([0.01, 0.02, 0.005] * 3)  # metres, three key points
    out, y = rng.normal(size=(4, 9)), rng.normal(size=(4, 9))
    loss = recipe.make_loss(TrainConfig(loss="keypoint_mm"), torch.from_numpy(std))
    got = loss(torch.from_numpy(out).float(), torch.from_numpy(y).float()).item()
    diff_mm = ((out - y) * std * 1000).reshape(4, 3, 3)
    assert got == pytest.approx(np.linalg.norm(diff_mm, axis=-1).mean(), rel=1e-5)
    with pytest.raises(ConfigError, match="keypoint_mm"):
        TrainConfig(loss="keypoint_mm", target="pcc")


def test_keypoint_mm_loss_weighs_a_millimetre_of_every_point_alike():
    # the L1 loss on standardised targets counts a millimetre of a point with a small spread
    # more than one of the tip's; the metric loss counts them the same
    std = torch.tensor([0.001, 0.001, 0.001, 0.1, 0.1, 0.1])
    l1 = recipe.make_loss(TrainConfig(loss="l1"), std)
    mm = recipe.make_loss(TrainConfig(loss="keypoint_mm"), std)
    zero = torch.zeros(1, 6)
    base_off = torch.tensor([[1.0, 0, 0, 0, 0, 0]])  # 1 mm at the base point
    tip_off = torch.tensor([[0, 0, 0, 0.01, 0, 0]])  # 1 mm at the tip
    assert l1(base_off, zero) > 50 * l1(tip_off, zero)
    assert mm(base_off, zero).item() == pytest.approx(mm(tip_off, zero).item(), rel=1e-3)


def test_weight_average_follows_then_settles_to_its_time_constant():
    net = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    average = recipe.WeightAverage(net, time_constant_epochs=2, steps_per_epoch=50)
    with torch.no_grad():
        net[0].weight.fill_(0.0)
    average.update(net)  # the first update copies
    with torch.no_grad():
        net[0].weight.fill_(1.0)
    average.update(net)  # decay (1 + 1) / (10 + 1) at n = 1
    assert average.network[0].weight[0, 0].item() == pytest.approx(1 - 2 / 11)
    for _ in range(2000):
        average.update(net)
    assert average.network[0].weight[0, 0].item() == pytest.approx(1.0, abs=1e-6)
    # the batch-norm step counter is copied, not averaged
    net.train()
    net(torch.randn(4, 2))
    average.update(net)
    assert average.network[1].num_batches_tracked.dtype == torch.int64
    assert average.network[1].num_batches_tracked.item() == 1


def test_precision_auto_follows_the_hardware():
    cpu = torch.device("cpu")
    expected = "bf16" if recipe.cpu_has_bf16() else "fp32"
    assert recipe.resolve_precision("auto", cpu) == expected
    assert recipe.resolve_precision("fp32", cpu) == "fp32"
    with pytest.raises(ValueError, match="CUDA"):
        recipe.resolve_precision("amp", cpu)
    assert recipe.memory_format("bf16", cpu) == torch.contiguous_format
    assert recipe.memory_format("fp32", cpu) == torch.channels_last


def test_shuffled_split_has_the_block_splits_shares_in_a_seeded_order():
    blocks = block_split(np.arange(1000.0), 0.9, 0.1)
    shuffled = shuffled_split(1000, 0.9, 0.1, seed=3)
    for name in ("train", "val", "test"):
        assert (shuffled == name).sum() == (blocks == name).sum()
    test = np.flatnonzero(shuffled == "test")
    assert test.min() < 100 and test.max() > 900  # spread over the whole recording
    assert np.array_equal(shuffled, shuffled_split(1000, 0.9, 0.1, seed=3))
    assert not np.array_equal(shuffled, shuffled_split(1000, 0.9, 0.1, seed=4))
    via = resolve_split(np.arange(1000.0), None, 0.9, 0.1, mode="shuffled", seed=3)
    assert np.array_equal(via, shuffled)


def test_cosine_schedule_ends_with_the_planned_epochs_without_jumps():
    cfg = TrainConfig(lr_schedule="cosine", warmup_epochs=1, max_epochs=10)
    plan = recipe.EpochPlan(10, steps_per_epoch=10, warmup_steps=10)
    factor = recipe.lr_factor(cfg, 10, plan)
    plain = recipe.lr_factor(cfg, 10)
    assert [factor(s) for s in range(100)] == [plain(s) for s in range(100)], "an unchanged plan"
    before = factor(30)
    plan.replan(6, step=30)  # fewer epochs fit: the decay now ends with the sixth epoch
    assert factor(30) == pytest.approx(before), "no jump where the plan changed"
    assert factor(59) < 0.01 * before and factor(60) == pytest.approx(0.0)
    assert all(factor(s) > factor(s + 1) for s in range(30, 60))
    at_40 = factor(40)
    plan.replan(9, step=40)  # more epochs fit again: the decay slows, the rate does not rise
    assert factor(40) == pytest.approx(at_40)
    values = [factor(s) for s in range(40, 91)]
    assert all(a >= b for a, b in zip(values, values[1:])) and values[-1] == pytest.approx(0.0)
    resumed = recipe.EpochPlan(10, steps_per_epoch=10, warmup_steps=10)
    resumed.load_state_dict(plan.state_dict())
    assert recipe.lr_factor(cfg, 10, resumed)(50) == factor(50)
    assert factor(4) == pytest.approx(0.5), "the warm-up does not depend on the plan"


def test_epochs_are_planned_from_the_budget_and_the_last_epochs_pace():
    budget = TrainConfig(max_epochs=30, time_budget_min=1.0)  # 60 s
    assert recipe.plan_epochs(budget, 0, 0.0, []) == 30, "the first epoch's time is unknown"
    assert recipe.plan_epochs(budget, 2, 20.0, [10.0, 10.0]) == 6
    assert recipe.plan_epochs(budget, 3, 35.0, [5.0, 5.0, 15.0]) == 4, "the last epoch's pace"
    assert recipe.plan_epochs(budget, 3, 35.0, [15.0, 15.0, 5.0]) == 8
    assert recipe.plan_epochs(budget, 5, 59.0, [10.0] * 5) == 5, "nothing more fits: stop"
    assert recipe.plan_epochs(budget, 2, 2.0, [1.0, 1.0]) == 30, "at most max_epochs"
    assert recipe.plan_epochs(TrainConfig(max_epochs=7), 3, 1e9, [1e9]) == 7, "no budget"


def test_a_slower_epoch_shortens_the_plan_within_the_epoch():
    budget = TrainConfig(max_epochs=30, time_budget_min=1.0)  # 60 s
    # epoch 3 of 10 steps, 4 done at 1 s each after 20 s: it ends at 28 s (2 s of validation),
    # then 12 s epochs: 2 more fit
    assert recipe.plan_epochs_midway(budget, 3, (4, 10), 20.0, 1.0, 2.0) == 5
    # the same steps at 4 s each: this epoch ends at 46 s, no other 42 s epoch fits
    assert recipe.plan_epochs_midway(budget, 3, (4, 10), 20.0, 4.0, 2.0) == 3
    assert recipe.plan_epochs_midway(budget, 3, (4, 10), 20.0, 1e-3, 0.0) == 30, "max_epochs"


def test_precision_auto_times_every_supported_variant_and_keeps_the_fastest():
    from voke.config import PreprocessConfig
    from voke.training import speed

    cpu = torch.device("cpu")
    cfg = TrainConfig(batch_size=4, preprocess=PreprocessConfig(output_size=64))
    candidates = speed.supported_variants("auto", cpu)
    assert [v.precision for v in candidates][:2] == ["fp32", "fp32"]
    assert len(candidates) == (4 if recipe.cpu_has_bf16() else 2)
    choice = speed.choose_variant(cfg, cpu, output_size=9, in_channels=2)
    assert choice.measured and set(choice.ms_per_sample) == {v.name for v in candidates}
    assert choice.ms_per_sample[choice.variant.name] == min(choice.ms_per_sample.values())
    assert speed.choose_variant(cfg, cpu, 9, 2) is choice, "measured once per process"
    fp32 = speed.supported_variants("fp32", cpu)
    assert [v.name for v in fp32] == ["fp32 NCHW", "fp32 channels-last"]
    recorded = speed.recorded_variant({"precision": "bf16"}, cpu)  # a run from before layouts
    assert recorded.name == "bf16 NCHW" and recorded.memory_format == torch.contiguous_format
    with pytest.raises(ValueError, match="needs a CUDA GPU"):
        speed.supported_variants("amp", cpu)
    with pytest.raises(ValueError, match="unknown layout"):
        speed.recorded_variant({"precision": "fp32", "layout": "NHWC"}, cpu)


def test_search_variants_change_only_what_they_name(tmp_path):
    path = tmp_path / "search.yaml"
    path.write_text("variants:\n  - {name: a}\n  - {name: b, lr: 0.002, ema_epochs: 1}\n")
    base_path, variants = read_variants(path)
    assert base_path is None and [v["name"] for v in variants] == ["a", "b"]
    base = TrainConfig(max_epochs=99, time_budget_min=5.0)
    cfg = variant_config(base, variants[1], epochs=7)
    assert cfg == dataclasses.replace(
        base,
        lr=0.002,
        ema_epochs=1,
        max_epochs=7,
        time_budget_min=None,
        early_stopping_patience=0,
    )
    with pytest.raises(ConfigError, match="unknown TrainConfig fields"):
        variant_config(base, {"name": "c", "learning_rate": 1}, 7)
    path.write_text("variants:\n  - {name: a}\n  - {name: a}\n")
    with pytest.raises(ConfigError, match="repeats"):
        read_variants(path)
    rows = [
        {"name": n, "changes": "", "precision": "bf16", "train_min": "1", "best_epoch": "3"}
        | {k: v for k in ("test_tip_mean_pct", "test_tip_max_mm", "test_tip_max_pct")}
        | {"test_tip_mean_mm": v, "train_tip_mean_mm": "1"}
        for n, v in (("slow", "9"), ("good", "2"))
    ]
    table = results_markdown(rows, "d", 7)
    assert table.index("| good |") < table.index("| slow |")  # best first


def test_bench_train_times_every_precision_and_layout(tmp_path, capsys):
    import json

    from voke.cli import main
    from voke.config import PreprocessConfig, dump_config

    config = tmp_path / "tiny.yaml"
    dump_config(TrainConfig(batch_size=4, preprocess=PreprocessConfig(output_size=64)), config)
    code = main(["bench", "--train", "--train-config", str(config), "--train-steps", "2", "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["batch_size"] == 4 and result["input_size"] == 64
    variants = result["variants"]
    medians = {name: v["ms_per_sample"]["median"] for name, v in variants.items()}
    assert result["auto"] == min(medians, key=medians.get)
    choice = result["auto_choice"]  # precision: auto's own short timing, and how its pick fares
    assert choice["picked"] in variants and set(choice["ms_per_sample"]) == set(variants)
    ratio = medians[choice["picked"]] / medians[result["auto"]]
    assert choice["vs_fastest"] == pytest.approx(ratio) and choice["vs_fastest"] >= 1
    expected = {"fp32", "bf16"} if recipe.cpu_has_bf16() else {"fp32"}
    assert {v["precision"] for v in variants.values()} == expected
    assert {v["layout"] for v in variants.values()} == {"NCHW", "channels-last"}
    for v in variants.values():
        t = v["ms_per_sample"]
        assert 0 < t["min"] <= t["median"] <= t["p90"] and t["repeats"] >= 2


def test_mask_augmentation_shifts_within_bounds_and_keeps_binary_masks():
    size = 64
    x = torch.zeros(8, 2, size, size)
    x[:, :, 20:40, 28:36] = 1.0  # a bar in each camera's mask
    cfg = TrainConfig(augment_shift_px=4)
    assert recipe.augments(cfg) and not recipe.augments(TrainConfig())
    torch.manual_seed(0)
    out = recipe.augment_masks(x, cfg)
    assert out.shape == x.shape and set(out.unique().tolist()) <= {0.0, 1.0}
    assert torch.equal(out.sum(dim=(2, 3)), x.sum(dim=(2, 3)))  # moved, not cut or grown
    for b in range(8):
        for c in range(2):
            rows, cols = torch.nonzero(out[b, c], as_tuple=True)
            assert 16 <= rows.min() <= 24 and 24 <= cols.min() <= 32
    # each camera's mask moves on its own
    assert not torch.equal(out[:, 0], out[:, 1])
    torch.manual_seed(0)
    assert torch.equal(recipe.augment_masks(x, cfg), out)  # seeded: repeatable


def test_mask_augmentation_shifts_whole_pixels_and_leaves_the_batch_alone():
    size = 32
    x = torch.zeros(6, 2, size, size)
    x[:, :, 10:20, 12:16] = 1.0
    x[:, 1, 5, 5] = 1.0  # a second blob, so the cameras' masks differ
    before = x.clone()
    torch.manual_seed(3)
    out = recipe.augment_masks(x, TrainConfig(augment_shift_px=3))
    assert torch.equal(x, before)  # the caller's batch is not changed
    for b in range(6):
        for c in range(2):
            rows, cols = torch.nonzero(out[b, c], as_tuple=True)
            dy, dx = int(rows.min()) - (5 if c else 10), int(cols.min()) - (5 if c else 12)
            assert abs(dy) <= 3 and abs(dx) <= 3
            assert torch.equal(out[b, c], torch.roll(x[b, c], (dy, dx), dims=(0, 1)))
    erased = recipe.augment_masks(x, TrainConfig(augment_erase=1.0))
    assert torch.equal(x, before) and (erased <= x).all() and not torch.equal(erased, x)


def test_mask_augmentation_rotates_scales_and_erases():
    size = 64
    x = torch.zeros(16, 2, size, size)
    x[:, :, 8:56, 30:34] = 1.0  # a vertical bar through the centre
    torch.manual_seed(1)
    turned = recipe.augment_masks(x, TrainConfig(augment_rotate_deg=30, augment_scale=0.2))
    # a turned bar has its ends in other columns; its area changes by at most the scale squared
    assert (turned[:, :, 8, 30:34].sum(dim=-1) < 4).any()
    area = turned.sum(dim=(2, 3)) / x.sum(dim=(2, 3))
    assert ((area > 0.6) & (area < 1.5)).all()
    erased = recipe.augment_masks(torch.ones(4, 2, size, size), TrainConfig(augment_erase=1.0))
    holes = (erased == 0).sum(dim=(2, 3))
    assert (holes > 0).all() and (holes <= (size // 4 + 1) ** 2).all()
    with pytest.raises(ConfigError, match="augment"):
        TrainConfig(augment_scale=1.0)
