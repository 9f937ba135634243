"""Training pairs drawn like the test situation (pcdet_sot/datasets/pair_sampling.py): search
offsets from the labels' box displacements (SEARCH_OFFSET_DRAW), hard cases drawn more often
(HARD_CASE_WEIGHTS), the defaults drawing exactly what they drew before, bad values named."""
import numpy as np
import pytest
import torch
from torch.utils.data import WeightedRandomSampler

from pcdet_sot.config import ConfigError, cfg_from_list, cfg_from_yaml_file
from pcdet_sot.datasets import KittiTrackingDataset, SOTDatasetTemplate, build_dataloader
from pcdet_sot.datasets.pair_sampling import WeightedDistributedSampler, build_sampler
from pcdet_sot.datasets.synthetic.calib import format_calibration, make_calibration
from toy_world import ToyFrames

# one Car per row: track id, first frame, camera x, camera z (forward) per frame, occluded, truncated
CARS = [
    (0, 0, [1.0, 1.1, 0.9, 0.9, 1.2, 1.3, 1.1, 1.2], [10.0, 10.5, 11.4, 11.8, 13.1, 13.7, 14.2, 14.9], 0, 0),
    (1, 0, [-3.0] * 5, [45.0, 46.0, 47.1, 48.0, 49.2], 2, 0),            # far, occluded
    (2, 2, [-6.0, -5.8, -5.5, -5.4], [15.0, 15.3, 15.5, 16.0], 1, 1),     # occluded, truncated
    (3, 3, [5.0], [20.0], 0, 0),                                         # one frame: the pool
]
FAR, OCCLUDED = 3.0, 2.0
NO_AUG = {'DISABLE_AUG_LIST': [], 'AUG_CONFIG_LIST': []}


def label_lines():
    lines = []
    for track, first, xs, zs, occ, trunc in CARS:
        for i, (x, z) in enumerate(zip(xs, zs)):
            lines.append(f'{first + i} {track} Car {trunc} {occ} -1.5 100.0 120.0 200.0 220.0 1.5 1.6 3.9 '
                         f'{x} 1.7 {z} 0.1')
    return sorted(lines, key=lambda line: int(line.split()[0]))


@pytest.fixture(scope='module')
def root(tmp_path_factory):
    """A KITTI tracking folder, sequence 0000: the CARS labels, a synthetic calibration and
    scans of 300 points inside each box plus scattered ground."""
    root = tmp_path_factory.mktemp('pairs')
    for sub in ('label_02', 'calib', 'velodyne/0000'):
        (root / sub).mkdir(parents=True)
    (root / 'label_02' / '0000.txt').write_text('\n'.join(label_lines()) + '\n')
    (root / 'calib' / '0000.txt').write_text(format_calibration(make_calibration(np.random.default_rng(0))))
    cfg = config()
    ann = KittiTrackingDataset(cfg, 'train', root_path=root).get_annotations('0000')
    rng = np.random.default_rng(1)
    for frame in np.unique(ann['frames']):
        parts = [np.c_[rng.uniform(-30, 60, (500, 3)) * [1, 1, 0.02] - [0, 0, 1.7], rng.uniform(0, 1, 500)]]
        for box in ann['boxes'][ann['frames'] == frame]:
            local = rng.uniform(-0.5, 0.5, (300, 3)) * box[3:6]
            c, s = np.cos(box[6]), np.sin(box[6])
            parts.append(np.c_[local[:, 0] * c - local[:, 1] * s + box[0], local[:, 0] * s + local[:, 1] * c + box[1],
                               local[:, 2] + box[2], rng.uniform(0, 1, 300)])
        np.concatenate(parts).astype(np.float32).tofile(root / 'velodyne' / '0000' / f'{frame:06d}.bin')
    return root


def config(*overrides):
    """The Car replay dataset config (SEARCH_FRAME_Z previous_box, SEARCH_OFFSET [1.6, 1.6, 0.4]) on
    sequence 0000, no augmentation, with ``--set``-style ``overrides`` (DATA_CONFIG-relative keys)."""
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_replay_car.yaml')
    cfg.SPLITS = {'train': [0], 'test': [0]}
    cfg.RESAMPLE_POINTS_THRESHOLD = 5
    cfg.DATA_AUGMENTOR = NO_AUG
    return cfg_from_list(list(overrides), cfg, check=False)


def dataset(root, *overrides, seed=0):
    cfg = config(*overrides)
    return SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=root), training=True, seed=seed)


def label_displacements(ds, k):
    """Every (earlier box - later box) centre over k frames of the fixture's tracklets (N, 3)."""
    return np.concatenate([t.boxes[:-k, :3] - t.boxes[k:, :3] for t in ds.tracklets if len(t) > k])


def drawn_offsets(ds, repeats):
    """``(search centre - ground truth centre, sample index)`` of ``repeats`` passes over the dataset."""
    offsets, rows = [], []
    for _ in range(repeats):
        for i in range(len(ds)):
            sample = ds[i]
            offsets.append(-sample['gt_boxes'][:3].astype(np.float64))   # gt in the search frame = gt - centre
            rows.append(i)
    return np.array(offsets), np.array(rows)


DISPLACEMENT = ('SEARCH_OFFSET_DRAW.MODE', 'displacement')


def test_offsets_are_the_labels_displacements(root):
    """GAP_WEIGHTS [1], no jitter: a search frame with a previous frame is centred exactly on the
    previous box (x, y, z: SEARCH_FRAME_Z previous_box), as the test tracker centres it; the
    median |xy| of the offsets drawn is that of the labels' frame-to-frame displacements."""
    ds = dataset(root, *DISPLACEMENT, 'SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [1.0],
                 'SEARCH_OFFSET_DRAW.JITTER', [0.0, 0.0, 0.0])
    offsets, rows = drawn_offsets(ds, 3)
    for offset, row in zip(offsets, rows):
        t, pos = ds.samples[row]
        boxes = ds.tracklets[t].boxes
        if pos > 0:
            np.testing.assert_allclose(offset, boxes[pos - 1, :3] - boxes[pos, :3], atol=2e-5)
        elif len(boxes) > 1:   # the first frame: the same pair seen from the second
            np.testing.assert_allclose(offset, boxes[0, :3] - boxes[1, :3], atol=2e-5)
    labels = label_displacements(ds, 1)
    assert np.all(np.min(np.abs(offsets[:, None] - labels[None]).max(-1), axis=1) < 2e-5)
    np.testing.assert_allclose(np.median(np.hypot(*offsets[:, :2].T)), np.median(np.hypot(*labels[:, :2].T)),
                               atol=0.1)


def test_offsets_with_gaps_and_jitter_stay_within_the_jitter_of_a_displacement(root):
    jitter = np.array([0.05, 0.05, 0.02])
    ds = dataset(root, *DISPLACEMENT, 'SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [0.6, 0.4],
                 'SEARCH_OFFSET_DRAW.JITTER', jitter.tolist(), seed=3)
    offsets, _ = drawn_offsets(ds, 8)
    labels = {k: label_displacements(ds, k) for k in (1, 2)}
    nearest = {k: np.abs(offsets[:, None] - v[None]) for k, v in labels.items()}
    within = {k: np.all(d <= jitter + 2e-5, axis=-1).any(axis=1) for k, d in nearest.items()}
    assert np.all(within[1] | within[2])
    assert 0.2 < within[2].mean() < 0.65   # about 40 % of draws are two frames apart
    assert np.abs(offsets).max(0)[2] > 0   # z moves with the box (previous_box)
    assert np.all(np.abs(offsets[:, :2]) <= 0.9 * 3.2 + 1e-6)


def test_defaults_draw_exactly_the_uniform_jitter(root):
    """Keys absent, or present with their defaults (MODE uniform, every weight 1): the same
    samples, bit for bit, and the first pair's centre is today's draw replayed by hand."""
    absent = config()
    del absent['SEARCH_OFFSET_DRAW'], absent['HARD_CASE_WEIGHTS']
    a = SOTDatasetTemplate(absent, KittiTrackingDataset(absent, 'train', root_path=root), training=True, seed=11)
    b = dataset(root, 'SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [0.2, 0.8], 'HARD_CASE_WEIGHTS.FAR_RANGE', 10.0, seed=11)
    assert a.displacements is None and b.displacements is None and b.sample_weights is None
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        for key in ('search_center', 'gt_boxes', 'template_size'):
            np.testing.assert_array_equal(sa[key], sb[key])
        for branch in ('template', 'search'):
            np.testing.assert_array_equal(sa[branch]['voxels'], sb[branch]['voxels'])

    c = dataset(root, seed=5)
    rng = np.random.default_rng(5)
    trk = c.tracklets[0]
    near = np.flatnonzero(np.abs(np.asarray(trk.frames) - trk.frames[0]) <= c.template_frame_range)
    rng.choice(near[near != 0])
    jitter = rng.uniform(-np.array([1.6, 1.6, 0.4]), np.array([1.6, 1.6, 0.4]))
    np.testing.assert_allclose(c[0]['search_center'], trk.boxes[0, :3] + jitter, atol=1e-5)

    _, loader, sampler = build_dataloader(config(), batch_size=2, dist=False, root_path=root, seed=4)
    assert sampler is None and loader.sampler.__class__.__name__ == 'RandomSampler'


def hard_dataset(root):
    return dataset(root, 'HARD_CASE_WEIGHTS.FAR', FAR, 'HARD_CASE_WEIGHTS.OCCLUDED', OCCLUDED)


def test_hard_case_weights_follow_the_labels(root):
    ds = hard_dataset(root)
    by_track = {}
    for (t, pos), w in zip(ds.samples, ds.sample_weights):
        by_track.setdefault(ds.tracklets[t].obj_id, set()).add(float(w))
    # far and occluded: the larger weight; occluded (and truncated, weight 1) near: OCCLUDED; the rest 1
    assert by_track == {0: {1.0}, 1: {FAR}, 2: {OCCLUDED}, 3: {1.0}}
    assert [t.occluded.tolist() for t in ds.tracklets] == [[0] * 8, [2] * 5, [1] * 4, [0]]
    assert [t.truncated.tolist() for t in ds.tracklets] == [[0.0] * 8, [0.0] * 5, [1.0] * 4, [0.0]]
    ds_trunc = dataset(root, 'HARD_CASE_WEIGHTS.TRUNCATED', 4.0)
    assert sorted(set(ds_trunc.sample_weights.tolist())) == [1.0, 4.0]


def test_hard_cases_are_drawn_with_the_stated_ratio(root):
    """The share of each group among the draws is its share of the total weight (seeded; 4 sigma)."""
    ds = hard_dataset(root)
    groups = {w: ds.sample_weights == w for w in (1.0, OCCLUDED, FAR)}
    expected = {w: w * m.sum() / ds.sample_weights.sum() for w, m in groups.items()}
    generator = torch.Generator()
    generator.manual_seed(0)
    sampler = build_sampler(ds, dist=False, training=True, generator=generator)
    assert isinstance(sampler, WeightedRandomSampler) and len(sampler) == len(ds)
    draws = np.concatenate([list(sampler) for _ in range(400)])
    for w, mask in groups.items():
        share = mask[draws].mean()
        assert abs(share - expected[w]) < 4 * np.sqrt(expected[w] * (1 - expected[w]) / draws.size), (w, share)
    assert abs(expected[FAR] - FAR * 5 / (8 + 1 + FAR * 5 + OCCLUDED * 4)) < 1e-12

    _, _, loader_sampler = build_dataloader(config('HARD_CASE_WEIGHTS.FAR', FAR), batch_size=2, dist=False,
                                            root_path=root, seed=1)
    assert isinstance(loader_sampler, WeightedRandomSampler)


def test_distributed_ranks_split_one_weighted_draw(root):
    """Two ranks: each draws half (rounded up), together the one weighted sequence of the epoch,
    whatever their own seeds; another epoch draws another sequence."""
    weights = hard_dataset(root).sample_weights
    ranks = [WeightedDistributedSampler(weights, num_replicas=2, rank=r, seed=7) for r in (0, 1)]
    single = WeightedDistributedSampler(weights, num_replicas=1, rank=0, seed=7)
    for epoch in (0, 1):
        for s in ranks + [single]:
            s.set_epoch(epoch)
        parts = [list(s) for s in ranks]
        assert [len(p) for p in parts] == [len(r) for r in ranks] == [(len(weights) + 1) // 2] * 2
        merged = np.empty(2 * len(parts[0]), dtype=np.int64)
        merged[0::2], merged[1::2] = parts
        np.testing.assert_array_equal(merged[:len(single)], list(single))
    ranks[0].set_epoch(0)
    assert list(ranks[0]) != parts[0]


@pytest.mark.parametrize('key, value, message', [
    ('SEARCH_OFFSET_DRAW.MODE', 'displacment', r"SEARCH_OFFSET_DRAW\.MODE: 'displacment' is not one of uniform"),
    ('SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [0.5, -0.5], r'SEARCH_OFFSET_DRAW\.GAP_WEIGHTS: \[0\.5, -0\.5\]'),
    ('SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [0.0, 0.0], r'SEARCH_OFFSET_DRAW\.GAP_WEIGHTS: \[0\.0, 0\.0\] sums to 0'),
    ('SEARCH_OFFSET_DRAW.GAP_WEIGHTS', [0.0] * 8 + [1.0], r'GAP_WEIGHTS: k = 9 has weight 1 but no tracklet'),
    ('SEARCH_OFFSET_DRAW.JITTER', [0.1], r'SEARCH_OFFSET_DRAW\.JITTER: \[0\.1\] must be 2 or 3'),
    ('HARD_CASE_WEIGHTS.FAR', -2.0, r'HARD_CASE_WEIGHTS\.FAR: -2\.0 is not a finite number > 0'),
    ('HARD_CASE_WEIGHTS.FAR_RANGE', 0.0, r'HARD_CASE_WEIGHTS\.FAR_RANGE: 0\.0 is not'),
    ('HARD_CASE_WEIGHTS.OCCLUDED', float('nan'), r'HARD_CASE_WEIGHTS\.OCCLUDED: nan is not'),
])
def test_bad_values_name_the_key_and_the_value(root, key, value, message):
    with pytest.raises(ValueError, match=message):
        dataset(root, *DISPLACEMENT, key, value)


def test_config_check_and_datasets_without_occlusion_name_the_key():
    cfg = cfg_from_yaml_file('cfgs/kitti_replay_models/pillartrack_small_car.yaml')
    with pytest.raises(ConfigError, match=r"SEARCH_OFFSET_DRAW\.MODE: expected one of 'uniform', 'displacement', "
                                          r"got 'displacment'.*did you mean 'displacement'"):
        cfg_from_list(['DATA_CONFIG.SEARCH_OFFSET_DRAW.MODE', 'displacment'], cfg)
    with pytest.raises(ValueError, match=r'JITTER: a z jitter \(0\.1\) needs SEARCH_FRAME_Z previous_box'):
        tracking = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking_car.yaml')
        tracking.SEARCH_OFFSET_DRAW.JITTER = [0.1, 0.1, 0.1]
        SOTDatasetTemplate(tracking, ToyFrames(seed=0), training=True)
    toy = config('HARD_CASE_WEIGHTS.OCCLUDED', 2.0)
    toy.CATEGORY = 'All'
    with pytest.raises(ValueError, match=r'HARD_CASE_WEIGHTS\.OCCLUDED: 2 needs occluded labels, which ToyFrames'):
        SOTDatasetTemplate(toy, ToyFrames(seed=0), training=True)
