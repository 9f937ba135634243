"""The PFN's inputs as the sparse VFE feeds them (pcdet_sot.inference.point_features.pfn_inputs):
the pyramid levels laid out level by level, and the Linear's weight columns in that order; the
same rows made a block at a time (PointRows.blocks) and the single-layer PFN streamed over them."""
import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.inference.parity import randomize_untrained_layers
from pcdet_sot.inference import pfn as pfn_module
from pcdet_sot.inference.pfn import pfn_points, streams
from pcdet_sot.inference.pfn_product import BLOCK_ROWS
from pcdet_sot.inference.point_features import PointRows, pfn_input_rows, pfn_inputs
from pcdet_sot.inference.runner import sparse_vfe_forward
from pcdet_sot.models.model_utils.dummy_inputs import random_branch
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.models.vfe.pyramid_pillar_vfe import pyramid_encode

INFO = dict(point_cloud_range=np.array([-3.2, -3.2, -3.0, 3.2, 3.2, 1.0], np.float32),
            voxel_size=np.array([0.1, 0.1, 4.0], np.float32), grid_size=np.array([64, 64, 1]), num_point_features=4)
ARGS = (4, INFO['voxel_size'], INFO['point_cloud_range'])


@pytest.mark.parametrize('bits', [1, 2, 3, 4])
def test_the_pass_encodes_the_pyramid_bit_for_bit_in_level_order(bits):
    vfe = PyramidPillarVFE(EasyDict(NUM_FILTERS=[32], BITS=bits), *ARGS)
    branch = random_branch(INFO, [300], 16, np.random.default_rng(bits))
    # points on a 1/8 m lattice: every raw value and offset a multiple of 1/8, so halves (ties of
    # the rounding) at every scale; and points far out: large levels
    lattice = np.random.default_rng(bits + 10).integers(-96, 96, branch['voxels'].shape) / 8.0
    branch['voxels'] = torch.from_numpy(lattice.astype(np.float32))
    branch['voxels'][:20, :, :3] *= 40
    encoded, pillar_index = vfe.valid_point_features(branch)   # torch: pyramid_encode
    rows, index, columns = pfn_inputs(vfe, branch)
    assert sorted(columns.tolist()) == list(range(encoded.shape[1]))
    assert torch.equal(index, pillar_index)
    assert torch.equal(rows, encoded[:, columns])
    assert not torch.equal(rows, encoded)   # the layouts do differ
    levels = encoded.view(len(encoded), -1, bits + 1)[..., :bits]
    assert ((levels * 2).remainder(2) == 1).sum() == 0 and (levels.abs() >= 2).any()   # integers, some large


class OwnEncoding(PyramidPillarVFE):
    def encode(self, features):
        return super().encode(features) * 2


def test_pfn_inputs_reorder_only_the_pyramid_encoding_they_know():
    branch = random_branch(INFO, [60], 16, np.random.default_rng(0))
    for vfe, reordered in ((PyramidPillarVFE(EasyDict(NUM_FILTERS=[32], BITS=2), *ARGS), True),
                           (OwnEncoding(EasyDict(NUM_FILTERS=[32]), *ARGS), False),
                           (PillarVFE(EasyDict(NUM_FILTERS=[32]), *ARGS), False)):
        expected, expected_index = vfe.valid_point_features(branch)
        rows, pillar_index, columns = pfn_inputs(vfe, branch)
        assert torch.equal(pillar_index, expected_index)
        assert (columns is not None) == reordered, type(vfe).__name__
        assert torch.equal(rows, expected[:, columns] if reordered else expected)


@pytest.mark.parametrize('cls, filters, activation', [(PyramidPillarVFE, [32], 'LeakyReLU'),
                                                      (PyramidPillarVFE, [16, 32], 'LeakyReLU'),
                                                      (PillarVFE, [32], 'ReLU'), (PillarVFE, [16, 32], 'LeakyReLU'),
                                                      (OwnEncoding, [32], 'LeakyReLU')])
def test_the_sparse_vfe_on_reordered_rows_and_folded_norms_is_the_vfe(cls, filters, activation):
    torch.manual_seed(0)
    vfe = cls(EasyDict(NUM_FILTERS=filters, ACTIVATION=activation), *ARGS)
    randomize_untrained_layers(vfe, seed=1)   # BatchNorm statistics far from the identity
    vfe.eval()
    branch = random_branch(INFO, [200], 32, np.random.default_rng(0))
    branch['voxel_num_points'][:7] = 0
    with torch.inference_mode():
        expected = vfe(dict(branch))['pillar_features']
        kernel = sparse_vfe_forward(vfe, dict(branch), point_kernel=True)['pillar_features']
        tensors = sparse_vfe_forward(vfe, dict(branch), point_kernel=False)['pillar_features']
    assert expected.abs().max() > 0.1
    torch.testing.assert_close(kernel, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(tensors, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize('bits', [0, 3])
@pytest.mark.parametrize('block_rows', [1, 7, 100, 5000])
def test_rows_made_a_block_at_a_time_are_the_whole_rows(bits, block_rows):
    """Blocks that end inside a pillar (whose mean is over all its points), after empty pillars,
    and a last block of fewer rows: concatenated, the whole rows bit for bit."""
    vfe = PyramidPillarVFE(EasyDict(NUM_FILTERS=[32], BITS=bits or 1), *ARGS) if bits else \
        PillarVFE(EasyDict(NUM_FILTERS=[32]), *ARGS)
    branch = random_branch(INFO, [150, 90], 32, np.random.default_rng(block_rows))
    branch['voxel_num_points'][[0, 5, 6, 149]] = 0
    point_rows = PointRows(vfe, branch, bits)
    rows, index = point_rows.whole()
    assert point_rows.count == len(rows) > 2000
    blocks = [(r.clone(), i.clone()) for r, i in point_rows.blocks(block_rows)]   # buffers are reused
    assert all(len(r) == block_rows for r, _ in blocks[:-1]) and 0 < len(blocks[-1][0]) <= block_rows
    assert torch.equal(torch.cat([r for r, _ in blocks]), rows) and torch.equal(torch.cat([i for _, i in blocks]), index)


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason='this torch build has no oneDNN')
@pytest.mark.parametrize('cls', [PyramidPillarVFE, PillarVFE])
def test_the_sparse_vfe_streams_many_rows_of_a_single_layer_pfn(cls, monkeypatch):
    """Past a block of rows, the fused single-layer PFN runs on rows made block by block: the
    values of the fused product on the whole rows; two layers, or no fusion, take the whole rows."""
    calls = []
    real = pfn_module.pfn_streamed
    monkeypatch.setattr('pcdet_sot.inference.runner.pfn_streamed', lambda *a: calls.append(1) or real(*a))
    torch.manual_seed(0)
    for filters, fused, streamed in (([32], True, True), ([32], False, False), ([16, 32], True, False)):
        vfe = cls(EasyDict(NUM_FILTERS=filters, ACTIVATION='LeakyReLU'), *ARGS)
        randomize_untrained_layers(vfe, seed=1)
        vfe.eval()
        branch = random_branch(INFO, [2000, 2000], 32, np.random.default_rng(0))
        point_rows, columns = pfn_input_rows(vfe, branch)
        assert point_rows.count > 2 * BLOCK_ROWS + 100 and streams(vfe.pfn_layers, point_rows.count) == (len(filters) == 1)
        calls.clear()
        with torch.inference_mode():
            got = sparse_vfe_forward(vfe, dict(branch), point_kernel=True, fused_product=fused)['pillar_features']
            rows, index = point_rows.whole()
            whole = pfn_points(vfe.pfn_layers, rows, index, len(branch['voxels']), columns, fused_product=True)
            expected = vfe(dict(branch))['pillar_features']
        assert calls == ([1] if streamed else [])
        if streamed:
            assert torch.equal(got, whole)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
