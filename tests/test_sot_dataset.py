import numpy as np
import pytest
import torch

from kitti_tree import make_kitti_tree
from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import KittiTrackingDataset, SOTDatasetTemplate, Tracklet, build_dataloader, \
    load_data_to_device
from pcdet_sot.datasets.processor import SearchAugmentor, crop_search, crop_template
from pcdet_sot.tracking.builder import build_processor
from pcdet_sot.utils.box_utils import points_in_box

CLASS_FILES = {'Van': 'van', 'Cyclist': 'cyc', 'Pedestrian': 'ped', 'Car': 'car'}
FRAME0_POINTS = {'Van': 1000, 'Cyclist': 700, 'Pedestrian': 200}


def dataset_cfg(name):
    cfg = cfg_from_yaml_file(f'cfgs/dataset_configs/kitti_tracking_{name}.yaml')
    cfg.SPLITS = {'train': [0], 'test': [0]}
    return cfg


@pytest.fixture(scope='module')
def frame0_root(kitti_root, tmp_path_factory):
    """Sequence 0000 reduced to frame 0 (the one real scan): Van 0, Cyclist 1, Pedestrian 2."""
    return make_kitti_tree(tmp_path_factory.mktemp('kitti0'), kitti_root, first_frame_only=True)


def sample_points(branch):
    """The real (unpadded) points of a pillarized branch."""
    keep = np.arange(branch['voxels'].shape[1])[None, :] < branch['voxel_num_points'][:, None]
    return branch['voxels'][keep]


@pytest.mark.parametrize('category', list(FRAME0_POINTS))
def test_training_pair_from_the_real_frame(frame0_root, category):
    cfg = dataset_cfg(CLASS_FILES[category])
    capped = SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=frame0_root), training=True)
    assert capped[0]['search']['voxels'].shape[0] <= cfg.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS.train
    cfg.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS.train = 10 ** 6  # keep every pillar: all object points stay
    ds = SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=frame0_root), training=True, seed=0)
    assert len(ds) == 1 and len(ds.tracklets) == 1
    box = ds.tracklets[0].boxes[0]
    pcr = ds.processor.point_cloud_range
    for draw in range(4):
        sample = ds[0]
        gt = sample['gt_boxes']
        assert np.all(gt[:3] > pcr[:3]) and np.all(gt[:3] < pcr[3:]), gt  # centre inside the search range
        assert np.all(np.abs(gt[:2]) <= np.abs(ds.search_offset[:2]) * np.sqrt(2) * 1.05 + 1e-4)
        np.testing.assert_allclose(gt[3:6], box[3:6], rtol=0.051)  # only scaling touches the size
        np.testing.assert_allclose(sample['template_size'], box[3:6], rtol=1e-6)
        assert sample['search_center'][2] == 0 and sample['search_heading'] == gt[6]
        template = sample_points(sample['template'])
        assert template.shape[0] > FRAME0_POINTS[category] and template.shape[1] == 4
        # canonical frame: the template points fill the box around the origin
        assert np.all(np.abs(template[:, :3]) <= box[3:6] / 2 + 1e-4)
        # the augmented ground truth still holds the object's points of the augmented search
        search = sample_points(sample['search'])
        assert points_in_box(search, gt, scale=1.05).sum() >= 0.95 * template.shape[0]
        assert sample['sample_info'] == dict(seq='0000', obj_id=ds.tracklets[0].obj_id, search_frame=0,
                                             template_frame=0)


def test_all_category_loader_and_collate(frame0_root):
    cfg = dataset_cfg('car')
    cfg.CATEGORY = 'All'
    ds, loader, sampler = build_dataloader(cfg, batch_size=3, dist=False, training=True, root_path=frame0_root,
                                           seed=3)
    assert sampler is None and len(ds) == 3
    batch = next(iter(loader))
    assert batch['batch_size'] == 3
    for key, shape in [('template_size', (3, 3)), ('search_center', (3, 3)), ('search_heading', (3,)),
                       ('gt_boxes', (3, 7))]:
        assert batch[key].shape == shape and batch[key].dtype == np.float32
    for branch in ('template', 'search'):
        b = batch[branch]
        m = b['voxels'].shape[0]
        assert b['voxels'].shape == (m, 32, 4) and b['voxel_num_points'].shape == (m,)
        assert b['voxel_coords'].shape == (m, 4) and b['batch_size'] == 3
        assert sorted(np.unique(b['voxel_coords'][:, 0]).tolist()) == [0, 1, 2]
        assert (b['voxel_coords'][:, 1] == 0).all()
        assert (b['voxel_coords'][:, 2:] >= 0).all() and (b['voxel_coords'][:, 2:] < 64).all()
    assert {info['obj_id'] for info in batch['sample_info']} == {0, 1, 2}
    batch = load_data_to_device(batch, torch.device('cpu'))
    assert batch['search']['voxels'].dtype == torch.float32 and batch['search']['voxel_coords'].dtype == torch.int64
    assert batch['gt_boxes'].dtype == torch.float32 and batch['template']['batch_size'] == 3


def test_test_mode_tracklets_and_prepare_sample(frame0_root):
    cfg = dataset_cfg('van')
    ds, loader, _ = build_dataloader(cfg, batch_size=1, dist=False, training=False, root_path=frame0_root)
    assert len(ds) == 1 and isinstance(ds[0], Tracklet)
    assert next(iter(loader)) == [ds.tracklets[0]]
    (frame,) = list(ds.iter_frames(ds.tracklets[0]))
    box = frame['gt_box']
    template = ds.processor.crop_template(frame['points'], box)
    search = ds.processor.crop_search(frame['points'], box[:3])
    a = ds.processor.prepare_sample(template, search, box[3:6], [box[0], box[1], 0.0])
    # the tracker's processor, built from the config alone, makes the same sample
    live = build_processor(cfg)
    b = live.prepare_sample(live.crop_template(frame['points'], box), live.crop_search(frame['points'], box[:3]),
                            box[3:6], [box[0], box[1], 0.0])
    assert 'gt_boxes' not in a
    for branch in ('template', 'search'):
        for key in a[branch]:
            np.testing.assert_array_equal(a[branch][key], b[branch][key])
    batch = SOTDatasetTemplate.collate_batch([a, b])
    assert batch['search']['voxel_coords'].shape[0] == 2 * a['search']['voxel_coords'].shape[0]
    assert 'gt_boxes' not in batch


def test_collate_rejects_mixed_samples(frame0_root):
    cfg = dataset_cfg('ped')
    ds = SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=frame0_root), training=True, seed=0)
    with_gt = ds[0]
    without = {k: v for k, v in with_gt.items() if k != 'gt_boxes'}
    with pytest.raises(KeyError, match="'gt_boxes' is in some samples but not all"):
        SOTDatasetTemplate.collate_batch([with_gt, without])


def test_pairs_with_too_few_points_are_redrawn_then_fail(frame0_root):
    cfg = dataset_cfg('ped')
    cfg.RESAMPLE_POINTS_THRESHOLD = 100000
    ds = SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=frame0_root), training=True, seed=0)
    assert ds.make_training_pair(0, 0, 0) is None
    with pytest.raises(RuntimeError, match='no training pair with more than 100000 points'):
        ds[0]


def test_crops():
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-10, 10, (20000, 2)), rng.uniform(-3, 2, 20000), rng.uniform(0, 1, 20000)]
    points = points.astype(np.float32)
    box = np.array([4.0, -2.0, -0.5, 4.0, 1.8, 1.6, 0.7])
    inside = points_in_box(points, box)
    tmpl = crop_template(points, box)
    assert tmpl.shape == (inside.sum(), 4) and tmpl.dtype == np.float32
    assert np.all(np.abs(tmpl[:, :3]) <= box[3:6] / 2 + 1e-4)
    np.testing.assert_array_equal(np.sort(tmpl[:, 3]), np.sort(points[inside, 3]))
    assert crop_template(points, box, scale=1.5).shape[0] > crop_template(points, box, offset=0.2).shape[0] > \
        tmpl.shape[0]
    assert crop_template(np.zeros((0, 4), np.float32), box).shape == (0, 4)

    pcr = [-3.2, -3.2, -3.0, 3.2, 3.2, 1.0]
    search = crop_search(points, [4.0, -2.0, -0.5], pcr)
    want = points[(np.abs(points[:, 0] - 4.0) < 3.2) & (np.abs(points[:, 1] + 2.0) < 3.2) & (points[:, 2] < 1.0)]
    assert search.shape == want.shape
    np.testing.assert_allclose(np.sort(search[:, 2]), np.sort(want[:, 2]))  # z stays absolute
    np.testing.assert_allclose(np.sort(search[:, 0]), np.sort(want[:, 0] - 4.0), atol=1e-5)


def test_search_augmentation_moves_points_and_box_together():
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking.yaml').DATA_AUGMENTOR
    aug = SearchAugmentor(cfg)
    rng = np.random.default_rng(0)
    box = np.array([1.0, 0.5, -0.8, 4.0, 1.8, 1.6, 0.3])
    local = rng.uniform(-0.49, 0.49, (500, 3)) * box[3:6]
    c, s = np.cos(box[6]), np.sin(box[6])
    points = np.c_[local[:, 0] * c - local[:, 1] * s + box[0], local[:, 0] * s + local[:, 1] * c + box[1],
                   local[:, 2] + box[2], np.ones(500)].astype(np.float32)
    headings = []
    for _ in range(20):
        pts, new_box = aug(points, box, rng)
        assert points_in_box(pts, new_box).all()
        assert 0.95 <= new_box[3] / box[3] <= 1.05
        headings.append(new_box[6])
        np.testing.assert_array_equal(pts[:, 3], 1.0)
    assert np.ptp(headings) > 0.5  # rotations and flips really happen
    np.testing.assert_array_equal(points[:, 3], 1.0)  # input untouched
    assert aug.crop_margin() == pytest.approx(np.sqrt(2) / 0.95)
    with pytest.raises(KeyError, match='valid names: random_flip_y, random_rotation, random_scaling'):
        SearchAugmentor({'AUG_CONFIG_LIST': [{'NAME': 'random_world_flip'}]})


@pytest.mark.parametrize('name,cached_ids', [('car', [0, 1, 2]), ('ped', [1, 2])])
def test_crop_cache_gives_the_same_pairs_without_the_scan(kitti_root, tmp_path, name, cached_ids):
    """Pairs from cached regions equal pairs from the scan (same seed); once cached, the scan is
    not needed. The Van (4.4 m) is wider than the Pedestrian config's region: it is not cached."""
    root = make_kitti_tree(tmp_path / 'kitti', kitti_root, first_frame_only=True)
    plain_cfg = dataset_cfg(name)
    plain_cfg.CATEGORY = 'All'
    cached_cfg = dataset_cfg(name)
    cached_cfg.CATEGORY = 'All'
    cached_cfg.CROP_CACHE = {'ENABLED': True, 'PATH': str(tmp_path / 'cache')}

    def make(cfg):
        return SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=root), training=True, seed=5)

    def draw(ds, i):
        ds.set_seed(100 + i)
        return ds[i]

    plain, cached = make(plain_cfg), make(cached_cfg)
    assert plain.crop_cache is None and cached.crop_cache is not None
    want = [draw(plain, i) for i in range(len(plain))]
    first = [draw(cached, i) for i in range(len(cached))]
    files = sorted(cached.crop_cache.dir.rglob('*.npy'))
    assert [f.name for f in files] == [f'{i}_000000.npy' for i in cached_ids]
    for f in files:
        assert 0 < np.load(f).shape[0] < 123397 / 2  # a region, not the scan
    (root / 'velodyne' / '0000' / '000000.bin').unlink()  # from now on only the cache has the points
    reread = make(cached_cfg)
    for i, a in enumerate(want):
        samples = [first[i]]
        if reread.tracklets[i].obj_id in cached_ids:
            samples.append(draw(reread, i))
        for sample in samples:
            for branch in ('template', 'search'):
                for key in a[branch]:
                    np.testing.assert_array_equal(a[branch][key], sample[branch][key])
            np.testing.assert_array_equal(a['gt_boxes'], sample['gt_boxes'])
