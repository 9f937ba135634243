"""The last PFN layer of many points as a oneDNN-fused product over blocks of rows
(pcdet_sot.inference.pfn_product): the plain layer's values, its rows past the last block
included, and the runner's use of it (TorchRunner.fuses, on in every runner)."""
import numpy as np
import pytest
import torch
import torch.nn as nn
from easydict import EasyDict

from pcdet_sot.inference import pfn_product
from pcdet_sot.inference.parity import randomize_untrained_layers
from pcdet_sot.inference.pfn import folded_affine, pfn_points
from pcdet_sot.inference.pfn_product import BLOCK_ROWS, product_applies
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.models.vfe import PillarVFE

pytestmark = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason='this torch build has no oneDNN')
INFO = dict(voxel_size=np.array([0.1, 0.1, 4.0], np.float32),
            point_cloud_range=np.array([-3.2, -3.2, -3.0, 3.2, 3.2, 1.0], np.float32))


def rows_of_pillars(num_rows, num_pillars, width, seed=0):
    rng = np.random.default_rng(seed)
    index = np.sort(rng.integers(0, num_pillars, num_rows))
    index[(index >= 10) & (index < 20)] = 20   # pillars 10-19 have no row: 0
    return torch.from_numpy(rng.normal(0, 3, (num_rows, width)).astype(np.float32)), torch.from_numpy(index)


@pytest.mark.parametrize('activation', ['ReLU', 'LeakyReLU'])
@pytest.mark.parametrize('num_rows', [BLOCK_ROWS, 2 * BLOCK_ROWS + 1234])
def test_the_blocked_product_is_the_layer(activation, num_rows):
    torch.manual_seed(0)
    vfe = PillarVFE(EasyDict(NUM_FILTERS=[32], ACTIVATION=activation), 4, INFO['voxel_size'], INFO['point_cloud_range'])
    randomize_untrained_layers(vfe, seed=1)
    layers = vfe.eval().pfn_layers
    x, index = rows_of_pillars(num_rows, 3000, layers[0].linear.in_features)
    with torch.inference_mode():
        assert product_applies(layers[0].act, x)
        fused = pfn_points(layers, x, index, 3000, fused_product=True)
        plain = pfn_points(layers, x, index, 3000)
        weight, bias = folded_affine(layers[0])
        expected = torch.full((3000, 32), float('-inf')).scatter_reduce_(
            0, index[:, None].expand(-1, 32), layers[0].act(x @ weight.t() + bias), 'amax')
    torch.testing.assert_close(fused, plain, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fused, torch.where(torch.isfinite(expected), expected, torch.zeros_like(expected)),
                               atol=1e-5, rtol=1e-5)
    assert fused[10:20].eq(0).all() and fused[index[-1]].ne(0).any()   # the last row's pillar: in the tail


def test_the_product_applies_to_many_plain_rows_of_relu_family_layers():
    x = torch.zeros(BLOCK_ROWS, 10)
    assert product_applies(nn.ReLU(), x) and product_applies(nn.LeakyReLU(0.1), x)
    assert not product_applies(nn.ReLU(), x[:-1])   # fewer than a block: the plain product
    assert not product_applies(nn.GELU(), x)
    assert not product_applies(nn.ReLU(), x.double())
    assert not product_applies(nn.ReLU(), x.requires_grad_())


@pytest.mark.parametrize('fusion', [True, False])
def test_the_runner_uses_it_by_the_fusion_option(small_car_network, monkeypatch, fusion):
    from pcdet_sot.inference.point_features import pfn_inputs

    model, _ = small_car_network
    calls = []
    real = pfn_product.product_max
    monkeypatch.setattr('pcdet_sot.inference.pfn.product_max', lambda *a: calls.append(1) or real(*a))
    runner = type('Runner', (TorchRunner,), {'fuses': fusion})(model, FastPathOptions(batch_threads=1))
    vfe = model.vfe
    rng = np.random.default_rng(0)
    branch = {'voxels': torch.from_numpy(rng.normal(0, 1, (BLOCK_ROWS // 4, 8, 4)).astype(np.float32)),
              'voxel_num_points': torch.full((BLOCK_ROWS // 4,), 8, dtype=torch.int32),
              'voxel_coords': torch.from_numpy(rng.integers(0, 30, (BLOCK_ROWS // 4, 4)).astype(np.int32))}
    branch['voxel_coords'][:, :2] = 0
    with torch.inference_mode():
        features = runner._vfe_step(vfe, dict(branch))['pillar_features']
        rows, index, columns = pfn_inputs(vfe, branch)
        expected = pfn_points(vfe.pfn_layers, rows, index, BLOCK_ROWS // 4, columns)
    assert calls == ([1] if fusion else [])
    torch.testing.assert_close(features, expected, atol=1e-5, rtol=1e-5)
