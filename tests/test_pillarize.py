import numpy as np
import pytest
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.processor import Pillarizer, compute_grid_size, data_info_from_config

PCR = [-3.2, -3.2, -3.0, 3.2, 3.2, 1.0]


def pillarizer(**kw):
    args = dict(voxel_size=[0.1, 0.1, 4.0], point_cloud_range=PCR, max_points_per_voxel=32,
                max_number_of_voxels=10240)
    args.update(kw)
    return Pillarizer(**args)


def random_points(n, seed=0, spread=3.5):
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-spread, spread, (n, 2)), rng.uniform(-3.5, 1.5, n), rng.uniform(0, 1, n)]
    return pts.astype(np.float32)


def test_zero_points():
    out = pillarizer()(np.zeros((0, 4), np.float32))
    assert out['voxels'].shape == (0, 32, 4) and out['voxel_coords'].shape == (0, 3)
    assert out['voxel_num_points'].shape == (0,)
    assert out['voxels'].dtype == np.float32 and out['voxel_coords'].dtype == np.int32
    assert out['voxel_num_points'].dtype == np.int32


def test_one_point():
    out = pillarizer(deterministic=False)(np.array([[0.05, -3.15, 0.2, 0.7]], np.float32))
    assert out['voxel_coords'].tolist() == [[0, 0, 32]]  # (z, y, x)
    assert out['voxel_num_points'].tolist() == [1]
    np.testing.assert_array_equal(out['voxels'][0, 0], np.float32([0.05, -3.15, 0.2, 0.7]))
    assert not out['voxels'][0, 1:].any()


def test_grid_and_points_agree():
    """Every kept point lies in the pillar its coords name; every in-range point is kept
    (no limit hit); coords are inside the grid and unique; padding is zero."""
    pts = random_points(5000)
    p = pillarizer(max_points_per_voxel=1000)
    out = p(pts)
    assert p.grid_size.tolist() == [64, 64, 1]
    coords, num, vox = out['voxel_coords'], out['voxel_num_points'], out['voxels']
    assert (coords >= 0).all() and (coords < np.array([1, 64, 64])).all()
    assert len(np.unique(coords, axis=0)) == len(coords)
    lo, size = np.array(PCR[:3]), np.array([0.1, 0.1, 4.0])
    for v in range(len(coords)):
        cell = np.floor((vox[v, :num[v], :3] - lo) / size).astype(int)[:, ::-1]
        assert (cell == coords[v]).all()
        assert not vox[v, num[v]:].any()
    in_range = np.all((pts[:, :3] >= lo) & (pts[:, :3] < np.array(PCR[3:])), axis=1)
    assert num.sum() == in_range.sum() and in_range.sum() < len(pts)


def test_limits():
    pts = np.repeat(np.array([[0.01, 0.01, 0.0, 1.0]], np.float32), 50, axis=0)
    pts[:, 3] = np.arange(50)
    out = pillarizer(max_points_per_voxel=32)(pts)
    assert out['voxel_num_points'].tolist() == [32]
    np.testing.assert_array_equal(out['voxels'][0, :, 3], np.arange(32))  # first points kept
    out = pillarizer(max_number_of_voxels=10)(random_points(3000))
    assert out['voxels'].shape[0] == 10


def test_test_mode_is_deterministic_and_train_mode_draws():
    pts = random_points(20000, spread=3.0)
    det = pillarizer(max_number_of_voxels=500)
    a, b = det(pts), det(pts.copy())
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    # first appearance order
    first_in_range = pts[np.flatnonzero((pts[:, 2] >= -3) & (pts[:, 2] < 1))[0]]
    first = np.floor((first_in_range[:2] - np.array(PCR[:2])) / 0.1).astype(int)
    assert a['voxel_coords'][0].tolist() == [0, first[1], first[0]]
    rnd = pillarizer(max_number_of_voxels=500, deterministic=False)
    c = rnd(pts, np.random.default_rng(1))
    d = rnd(pts, np.random.default_rng(2))
    assert c['voxels'].shape[0] == 500
    assert not np.array_equal(c['voxel_coords'], d['voxel_coords'])
    e = rnd(pts, np.random.default_rng(1))
    np.testing.assert_array_equal(c['voxels'], e['voxels'])


def test_bad_inputs():
    with pytest.raises(ValueError, match='not a whole number'):
        compute_grid_size(PCR, [0.3, 0.3, 4.0])
    with pytest.raises(ValueError, match=r'points must be \(N, C>=3\)'):
        pillarizer()(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match='MAX_POINTS_PER_VOXEL'):
        pillarizer(max_points_per_voxel=0)


@pytest.mark.parametrize('name,grid,max_voxels', [('car', 64, 10240), ('ped', 160, 1024),
                                                   ('cyc', 128, 1024), ('van', 160, 1024)])
def test_class_configs(name, grid, max_voxels):
    cfg = cfg_from_yaml_file(f'cfgs/dataset_configs/kitti_tracking_{name}.yaml')
    info = data_info_from_config(cfg)
    assert info['grid_size'].tolist() == [grid, grid, 1] and info['num_point_features'] == 4
    for training in (True, False):
        p = Pillarizer.from_config(cfg, training)
        assert p.max_number_of_voxels == max_voxels and p.deterministic is not training
        assert p.max_points_per_voxel == 32
    np.testing.assert_allclose(info['point_cloud_range'][[2, 5]], [-3.0, 1.0])


def test_from_config_needs_the_mode():
    cfg = EasyDict(POINT_CLOUD_RANGE=PCR, DATA_PROCESSOR=dict(VOXEL_SIZE=[0.1, 0.1, 4.0], MAX_POINTS_PER_VOXEL=32,
                                                             MAX_NUMBER_OF_VOXELS={'train': 16}))
    assert Pillarizer.from_config(cfg, True).max_number_of_voxels == 16
    with pytest.raises(KeyError, match="no 'test' entry"):
        Pillarizer.from_config(cfg, False)


def test_collate_puts_the_sample_index_before_each_pillar_cell_in_sample_order():
    from pcdet_sot.datasets.processor.pair import BRANCHES, PairProcessor

    rng = np.random.default_rng(0)

    def branch(m):
        return dict(voxels=rng.random((m, 4, 4), dtype=np.float32), voxel_num_points=rng.integers(1, 4, m),
                    voxel_coords=rng.integers(0, 64, (m, 3)).astype(np.int32))

    samples = [dict(template=branch(m), search=branch(m + 2), template_size=np.ones(3, np.float32))
               for m in (3, 0, 5)]   # the middle sample has no template pillar
    batch = PairProcessor.collate_batch(samples)
    for name in BRANCHES:
        coords = batch[name]['voxel_coords']
        rows = [np.c_[np.full(len(s[name]['voxel_coords']), i), s[name]['voxel_coords']] for i, s in enumerate(samples)]
        np.testing.assert_array_equal(coords, np.concatenate(rows))
        assert coords.dtype == np.int32 and batch[name]['batch_size'] == 3
        np.testing.assert_array_equal(batch[name]['voxels'], np.concatenate([s[name]['voxels'] for s in samples]))
