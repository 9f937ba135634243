"""PointPillarScatter: samples with 0 or 1 pillars, an empty last sample, bad coordinates."""
import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.map_to_bev import PointPillarScatter

NX, NY = 6, 5


def scatter(features, coords, batch_size, grid=(NX, NY, 1)):
    module = PointPillarScatter(model_cfg=EasyDict(NAME='PointPillarScatter', NUM_BEV_FEATURES=features.shape[1]),
                                grid_size=np.array(grid))
    batch = {'pillar_features': features, 'voxel_coords': torch.as_tensor(coords, dtype=torch.int32).reshape(-1, 4),
             'batch_size': batch_size}
    return module(batch)['spatial_features']


def test_one_pillar_then_empty_samples():
    feats = torch.tensor([[1.0, 2.0, 3.0]])
    out = scatter(feats, [[0, 0, 4, 1]], batch_size=3)  # sample 0: one pillar at y=4, x=1; 1 and 2 empty
    assert out.shape == (3, 3, NY, NX)
    assert out[0, :, 4, 1].tolist() == [1.0, 2.0, 3.0]
    out[0, :, 4, 1] = 0
    assert torch.count_nonzero(out) == 0


def test_empty_first_and_last_sample():
    feats = torch.arange(8, dtype=torch.float32).view(4, 2) + 1
    coords = [[1, 0, 0, 0], [1, 0, 4, 5], [1, 0, 2, 3], [2, 0, 1, 1]]
    out = scatter(feats, coords, batch_size=4)  # sample 0 and the last (3) empty
    assert out.shape == (4, 2, NY, NX)
    assert out.is_contiguous(memory_format=torch.channels_last)   # the canvas itself, not a copy
    assert torch.count_nonzero(out[0]) == 0 and torch.count_nonzero(out[3]) == 0
    expect = torch.zeros(4, 2, NY, NX)
    for f, (b, _, y, x) in zip(feats, coords):
        expect[b, :, y, x] = f
    torch.testing.assert_close(out, expect)


def test_no_pillars_at_all_and_gradient():
    out = scatter(torch.zeros(0, 4), np.zeros((0, 4)), batch_size=2)
    assert out.shape == (2, 4, NY, NX) and torch.count_nonzero(out) == 0
    feats = torch.ones(1, 4, requires_grad=True)
    scatter(feats, [[1, 0, 0, 2]], batch_size=2).sum().backward()
    assert feats.grad.tolist() == [[1.0] * 4]


def test_bad_coordinates_and_grid():
    with pytest.raises(ValueError, match='outside'):
        scatter(torch.ones(1, 2), [[0, 0, NY, 0]], batch_size=1)
    with pytest.raises(ValueError, match='outside'):
        scatter(torch.ones(1, 2), [[1, 0, 0, 0]], batch_size=1)  # sample index >= batch_size
    with pytest.raises(ValueError, match='one z cell'):
        scatter(torch.ones(1, 2), [[0, 0, 0, 0]], batch_size=1, grid=(NX, NY, 2))
