import numpy as np
import pytest
from easydict import EasyDict

from kitti_tree import make_kitti_tree
from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import KittiTrackingDataset, build_tracklets
from pcdet_sot.datasets.frame_dataset import FrameDataset

# the community protocol's KITTI test split (sequences 19, 20): frames and tracklets per class
TEST_SPLIT = {'Car': (6424, 120), 'Pedestrian': (6088, 62), 'Van': (1248, 16), 'Cyclist': (308, 8)}


@pytest.fixture(scope='module')
def kitti_tree(kitti_root, tmp_path_factory):
    return make_kitti_tree(tmp_path_factory.mktemp('kitti'), kitti_root, stand_in_calib=range(21))


@pytest.fixture(scope='module')
def test_split(kitti_tree):
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking.yaml')
    return KittiTrackingDataset(cfg, split='test', root_path=kitti_tree)


@pytest.mark.parametrize('category', list(TEST_SPLIT))
def test_test_split_counts(test_split, category):
    tracklets = build_tracklets(test_split, category)
    assert (sum(len(t) for t in tracklets), len(tracklets)) == TEST_SPLIT[category]
    assert all(t.category == category for t in tracklets)
    assert {t.seq for t in tracklets} <= {'0019', '0020'}


def test_all_gathers_the_four_classes(test_split):
    tracklets = build_tracklets(test_split, 'All')
    assert len(tracklets) == sum(n for _, n in TEST_SPLIT.values())
    assert sum(len(t) for t in tracklets) == sum(f for f, _ in TEST_SPLIT.values())


def test_tracklets_need_no_points(test_split):
    # sequences 19 and 20 have no scans in the shared data; building must not touch them
    assert not (test_split.root_path / 'velodyne' / '0019').exists()
    assert len(build_tracklets(test_split, 'Car')) == TEST_SPLIT['Car'][1]


def test_tracklet_matches_raw_label_lines(kitti_tree, kitti_root):
    """Every tracklet's frames are exactly the (sorted) label lines of its track id, boxes in
    step; frames where the object is unlabelled are skipped (Car 40 of sequence 4 has gaps)."""
    ds = KittiTrackingDataset(EasyDict(SPLITS={'some': [4, 19]}), 'some', root_path=kitti_tree)
    raw = {}
    for seq in ds.sequences:
        for line in (kitti_root / 'label_02' / f'{seq}.txt').read_text().splitlines():
            cols = line.split()
            if cols[2] in ('Car', 'Pedestrian', 'Van', 'Cyclist'):
                raw.setdefault((seq, int(cols[1])), []).append(int(cols[0]))
    tracklets = build_tracklets(ds, 'All')
    assert {(t.seq, t.obj_id) for t in tracklets} == set(raw)
    for t in tracklets:
        assert t.frames == sorted(raw[(t.seq, t.obj_id)])
        ann = ds.get_annotations(t.seq)
        rows = np.flatnonzero(ann['obj_ids'] == t.obj_id)
        np.testing.assert_array_equal(t.boxes, ann['boxes'][rows[np.argsort(ann['frames'][rows])]])
    (car40,) = [t for t in tracklets if (t.seq, t.obj_id) == ('0004', 40)]
    assert car40.frames[0] == 0 and car40.frames[-1] == 32 and len(car40) == 13


def test_splits_from_config_and_override(kitti_tree):
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking.yaml')
    assert KittiTrackingDataset(cfg, 'train', root_path=kitti_tree).sequences == [f'{i:04d}' for i in range(17)]
    assert KittiTrackingDataset(cfg, 'val', root_path=kitti_tree).sequences == ['0017', '0018']
    cfg.SPLITS.test = [3, '0007']
    ds = KittiTrackingDataset(cfg, 'test', root_path=kitti_tree)
    assert ds.sequences == ['0003', '0007']
    assert {t.seq for t in build_tracklets(ds, 'Car')} == {'0003', '0007'}


def test_unknown_category_lists_valid_ones(test_split):
    with pytest.raises(KeyError, match='Car, Pedestrian, Van, Cyclist, All'):
        build_tracklets(test_split, 'Truck')


class _TwoFrames(FrameDataset):
    """A detection-style dataset in memory: the interface is all build_tracklets needs."""
    CATEGORIES = {'car': ('car',)}
    sequences = ['a']

    def frame_ids(self, seq):
        return [0, 1, 2]

    def get_annotations(self, seq):
        return dict(frames=np.array([2, 0, 0, 2]), obj_ids=np.array([5, 5, 7, 5]),
                    names=np.array(['car', 'car', 'bus', 'car']), boxes=np.arange(28.0).reshape(4, 7))

    def get_points(self, seq, frame):
        return np.zeros((0, 4), np.float32)


def test_any_frame_dataset_and_duplicates():
    ds = _TwoFrames()
    with pytest.raises(ValueError, match='object 5 is labelled twice in frame 2'):
        build_tracklets(ds, 'car')
    frame = ds.get_frame('a', 0)
    assert frame['obj_ids'].tolist() == [5, 7] and frame['names'].tolist() == ['car', 'bus']


def test_frame_dataset_builds_sorted_tracklets():
    class OneCar(_TwoFrames):
        def get_annotations(self, seq):
            return dict(frames=np.array([2, 0, 0]), obj_ids=np.array([5, 5, 7]),
                        names=np.array(['car', 'car', 'bus']), boxes=np.arange(21.0).reshape(3, 7))
    (t,) = build_tracklets(OneCar(), 'car')
    assert (t.seq, t.obj_id, t.category, t.frames) == ('a', 5, 'car', [0, 2])
    np.testing.assert_array_equal(t.boxes[:, 0], [7.0, 0.0])


def test_eval_min_first_box_points_filter(kitti_root, tmp_path, caplog):
    """Sequence 0000 has its first scan (Pedestrian track 2 holds hundreds of points there);
    sequence 0001 has no scans, so its first boxes hold no point. Training keeps everything."""
    root = make_kitti_tree(tmp_path / 'kitti', kitti_root, stand_in_calib=[1])
    splits = {'train': [0, 1]}
    counts = {}
    for minimum in (0, 1, 100000):
        ds = KittiTrackingDataset(EasyDict(SPLITS=splits, EVAL_MIN_FIRST_BOX_POINTS=minimum),
                                  split='train', root_path=root)
        tracklets = build_tracklets(ds, 'Pedestrian')
        assert ds.filter_tracklets(tracklets, training=True) == tracklets
        with caplog.at_level('INFO'):
            kept = ds.filter_tracklets(tracklets, training=False)
        counts[minimum] = sorted((t.seq, t.obj_id) for t in kept)
        everything = sorted((t.seq, t.obj_id) for t in tracklets)
    assert counts[0] == everything and len({s for s, _ in everything}) == 2
    assert counts[1] == [('0000', 2)]
    assert counts[100000] == []
    assert f'dropped {len(everything) - 1} of {len(everything)} tracklets with < 1 LiDAR points' in caplog.text
