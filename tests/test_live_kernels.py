"""The compiled layers of the ``compiled`` back-end equal PyTorch's up to float rounding."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from voke.live.backends import (
    CompiledBackend,
    CompiledFirstBlock,
    CompiledHead,
    OnnxBackend,
    make_backend,
    onnx_bytes,
)
from voke.live.fast_preprocess import max_abs_difference
from voke.live.kernels import (
    LargestComponent,
    quantize_columns,
    sparse_linear,
    sparse_linear_int8,
)
from voke.nets.vgg_s_bn import VGGsBN
from voke.preprocess import background_difference, largest_component


@pytest.fixture(scope="module")
def net() -> VGGsBN:
    """A VGG-s-bn whose batch norms are not the identity (as after training)."""
    torch.manual_seed(3)
    model = VGGsBN(output_size=9)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.3, 0.3)
    return model.eval()


def _masks(batch: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    masks = rng.random((batch, 2, 256, 256)) < 0.2
    masks[:, :, 100:160, 40:220] = True  # a robot-sized blob
    masks[:, :, 0, :] = True  # the border, where the batch norm meets the zero padding
    return masks


def test_first_block_equals_pytorch_for_bool_and_float_masks(net):
    masks = _masks(3)
    first = CompiledFirstBlock(net)
    with torch.no_grad():
        modules = list(net.features)[: CompiledFirstBlock.N_MODULES]
        expected = torch.nn.Sequential(*modules)(torch.from_numpy(masks.astype(np.float32)))
    for inputs in (masks, masks.astype(np.float32)):
        out = first(inputs)
        assert out.shape == (3, 6, 128, 128) and out.dtype == np.float32
        np.testing.assert_allclose(out, expected.numpy(), rtol=0, atol=2e-5)


def test_sparse_linear_skips_zero_inputs_exactly_and_handles_dense_ones():
    rng = np.random.default_rng(1)
    weight_t = rng.standard_normal((300, 70)).astype(np.float32)
    bias = rng.standard_normal(70).astype(np.float32)
    for density in (0.0, 0.05, 1.0):
        x = (rng.random(300) * (rng.random(300) < density)).astype(np.float32)
        out = np.full(70, np.nan, np.float32)
        sparse_linear(x, weight_t, bias, False, out)
        np.testing.assert_allclose(out, bias + x @ weight_t, rtol=1e-5, atol=1e-5)
        relu = np.full(70, np.nan, np.float32)
        sparse_linear(x, weight_t, bias, True, relu)
        np.testing.assert_allclose(relu, np.maximum(out, 0), rtol=1e-6, atol=1e-6)


def test_int8_weights_round_each_output_by_its_own_scale():
    rng = np.random.default_rng(4)
    weight_t = rng.standard_normal((300, 70)).astype(np.float32) * rng.uniform(0.01, 5, 70)
    weight_t[:, 5] = 0  # an output without weights keeps scale 1
    weight_q, scale = quantize_columns(weight_t)
    assert weight_q.dtype == np.int8 and scale.shape == (70,) and scale[5] == 1
    assert np.abs(weight_q).max(axis=0)[np.arange(70) != 5].min() == 127
    assert np.all(np.abs(weight_q * scale - weight_t) <= scale / 2 * (1 + 1e-6))
    bias = rng.standard_normal(70).astype(np.float32)
    for density in (0.0, 0.05, 1.0):
        x = (rng.random(300) * (rng.random(300) < density)).astype(np.float32)
        out = np.full(70, np.nan, np.float32)
        sparse_linear_int8(x, weight_q, scale, bias, False, out)
        np.testing.assert_allclose(out, bias + scale * (x @ weight_q), rtol=1e-5, atol=1e-5)
        relu = np.full(70, np.nan, np.float32)
        sparse_linear_int8(x, weight_q, scale, bias, True, relu)
        np.testing.assert_allclose(relu, np.maximum(out, 0), rtol=1e-6, atol=1e-6)


def test_compiled_w8_is_the_network_with_fc1s_weights_rounded(net):
    masks = _masks(2, seed=6)
    backend = make_backend("compiled-w8", net, threads=2)
    assert isinstance(backend, CompiledBackend) and backend.name == "compiled-w8"
    assert backend.head.dense is None  # int8 weights: the kernel reads 8 MB for any input
    rounded = copy.deepcopy(net)
    with torch.no_grad():
        weight_q, scale = quantize_columns(rounded.head[1].weight.numpy().T.copy())
        rounded.head[1].weight.copy_(torch.from_numpy((weight_q * scale).T.copy()))
    np.testing.assert_allclose(
        backend(masks), make_backend("torch", rounded)(masks), rtol=0, atol=1e-5
    )
    exact = make_backend("torch", net)(masks)
    assert 0 < np.abs(backend(masks) - exact).max() < 0.05 * np.abs(exact).max()


def test_head_equals_pytorch_sparse_or_dense(net):
    rng = np.random.default_rng(2)
    features = np.maximum(rng.standard_normal((4, 8192)), 0).astype(np.float32)  # half are 0
    sparse = features * (rng.random((4, 8192)) < 0.1)  # as sparse as on a trained run
    dense_calls = []

    def dense(x: np.ndarray) -> np.ndarray:
        dense_calls.append(len(x))
        return OnnxBackend(onnx_bytes(net.head, (1, 8192)))(x)

    head = CompiledHead(net.head, dense, max_density=0.3)
    for inputs, calls in ((sparse, []), (features, [4])):
        with torch.no_grad():
            expected = net.head(torch.from_numpy(inputs)).numpy()
        np.testing.assert_allclose(head(inputs), expected, rtol=0, atol=1e-5)
        assert dense_calls == calls  # the sparse kernel for sparse inputs, else ONNX Runtime
    np.testing.assert_allclose(
        CompiledHead(net.head)(features), head(features), rtol=0, atol=1e-5
    )  # the sparse kernel is right for dense inputs too


def test_compiled_backend_equals_eager_and_other_networks_fall_back_to_onnx(net):
    masks = _masks(2, seed=5)
    backend = make_backend("compiled", net, threads=2)
    assert isinstance(backend, CompiledBackend) and backend.name == "compiled"
    reference = make_backend("torch", net)(masks)
    np.testing.assert_allclose(backend(masks), reference, rtol=0, atol=1e-5)
    from voke.nets import build_net

    other = build_net("resnet18", 9).eval()
    fallback = make_backend("compiled", other, threads=2)
    assert not isinstance(fallback, CompiledBackend) and fallback.name == "compiled"
    np.testing.assert_allclose(
        fallback(masks), make_backend("torch", other)(masks), rtol=0, atol=1e-4
    )


def test_compiled_backend_is_safe_to_share_between_threads(net):
    from concurrent.futures import ThreadPoolExecutor

    backend = make_backend("compiled", net, threads=1)
    inputs = [_masks(1, seed=s) for s in range(6)]
    expected = [backend(m) for m in inputs]
    with ThreadPoolExecutor(3) as pool:
        for _ in range(3):
            results = list(pool.map(backend, inputs))
            for got, want in zip(results, expected):
                np.testing.assert_array_equal(got, want)


def _equal_blobs(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Squares of 1-3 px, many of the same size: ties for the largest region."""
    mask = np.zeros(shape, bool)
    for _ in range(rng.integers(1, 30)):
        y, x = rng.integers(0, max(1, shape[0] - 3)), rng.integers(0, max(1, shape[1] - 3))
        edge = rng.integers(1, 4)
        mask[y : y + edge, x : x + edge] = True
    return mask


def test_largest_component_equals_opencvs_ties_included():
    rng = np.random.default_rng(1)
    cases = [np.zeros((256, 256), bool), np.ones((256, 256), bool)]
    cases += [rng.random((256, 256)) < p for p in (0.1, 0.3, 0.45, 0.6)]
    cases += [_equal_blobs(rng, (256, 256)) for _ in range(60)]
    cases += [rng.random(tuple(rng.integers(1, 40, 2))) < 0.4 for _ in range(40)]
    cases += [_equal_blobs(rng, tuple(rng.integers(4, 40, 2))) for _ in range(40)]
    kernels = {}
    for mask in cases:
        kernel = kernels.setdefault(mask.shape, LargestComponent(*mask.shape))
        np.testing.assert_array_equal(kernel(mask), largest_component(mask))
    with pytest.raises(ValueError, match="bool mask"):
        LargestComponent(8, 8)(np.zeros((8, 9), bool))


def test_max_abs_difference_equals_the_reference_on_crops():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    background = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    for crop in (np.s_[:, :], np.s_[0:48, 8:56], np.s_[5:30, 3:28]):
        expected = background_difference(image[crop], background[crop])
        np.testing.assert_array_equal(max_abs_difference(image[crop], background[crop]), expected)
    gray, empty = image[..., 0], background[..., 1]
    np.testing.assert_array_equal(
        max_abs_difference(gray, empty), background_difference(gray, empty)
    )
