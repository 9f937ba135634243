"""NuScenesTrackingDataset on a tiny nuScenes database written by the test (tests/nuscenes_tiny.py),
loaded through the real nuscenes-devkit; and the package without the devkit."""
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from easydict import EasyDict

from pcdet_sot.datasets.nuscenes import INSTALL_HINT, NuScenesTrackingDataset, TRACKING_CLASSES, tracking_name
from pcdet_sot.utils.box_utils import limit_period, points_in_box, points_in_boxes_mask

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nuscenes_tiny import VERSION, write_tiny_nuscenes  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
TINY_SCENES = {'train': ['tiny-0001'], 'val': ['tiny-0002']}
FRAMES = ('global', 'sensor')


@pytest.fixture(scope='module')
def devkit():
    return pytest.importorskip('nuscenes.nuscenes', reason='nuscenes-devkit not installed (pip install -e .[nuscenes])')


@pytest.fixture(scope='module')
def world(devkit, tmp_path_factory):
    return write_tiny_nuscenes(tmp_path_factory.mktemp('nuscenes_tiny'))


def tiny_cfg(**overrides):
    cfg = EasyDict(DATASET='NuScenesTrackingDataset', VERSION=VERSION, SCENES=TINY_SCENES)
    cfg.update(overrides)
    return cfg


def make(world, split='val', frame='global', **overrides):
    return NuScenesTrackingDataset(tiny_cfg(COORDINATE_FRAME=frame, **overrides), split=split, root_path=world.root)


def tracklets_of(ds, category):
    from pcdet_sot.datasets.tracklets import build_tracklets
    return build_tracklets(ds, category)


def test_devkit_loads_the_tiny_database(world, devkit):
    nusc = devkit.NuScenes(version=VERSION, dataroot=str(world.root), verbose=False)
    assert [s['name'] for s in nusc.scene] == ['tiny-0001', 'tiny-0002']
    assert len(nusc.sample) == 9 and len(nusc.instance) == 11
    train, val = make(world, 'train'), make(world, 'val')
    assert train.sequences == ['tiny-0001'] and val.sequences == ['tiny-0002']
    assert train.frame_ids('tiny-0001') == [0, 1, 2, 3]
    assert val.frame_ids('tiny-0002') == [0, 1, 2, 3, 4]


@pytest.mark.parametrize('split,expected', [
    ('train', {'car': 2, 'pedestrian': 1, 'truck': 0, 'trailer': 0, 'bus': 0, 'all': 3}),
    ('val', {'car': 2, 'pedestrian': 1, 'truck': 1, 'trailer': 1, 'bus': 1, 'all': 6}),
])
def test_tracklet_counts(world, split, expected):
    ds = make(world, split)
    assert {cat: len(tracklets_of(ds, cat)) for cat in expected} == expected


def test_tracklets_follow_the_instance_chains(world):
    ds = make(world, 'val')
    by_inst = {world.objects[('tiny-0002', k)]['instance_token']: k for s, k in world.objects if s == 'tiny-0002'}
    for trk in tracklets_of(ds, 'all'):
        key = by_inst[ds.nusc.instance[trk.obj_id]['token']]
        obj = world.objects[('tiny-0002', key)]
        assert trk.frames == obj['frames']
        assert trk.category == TRACKING_CLASSES[obj['category']]
    (ped,) = tracklets_of(make(world, 'train'), 'pedestrian')
    assert ped.frames == [0, 1, 3]  # not annotated in keyframe 2: prev/next skip it
    (trailer,) = tracklets_of(ds, 'trailer')
    assert trailer.frames == [1, 2, 3, 4]
    frame0 = ds.get_frame('tiny-0002', 0)  # every object of the keyframe (the trailer appears in 1)
    assert sorted(frame0['names'].tolist()) == ['bus', 'car', 'car', 'human.pedestrian.wheelchair', 'pedestrian',
                                                'truck']
    assert frame0['boxes'].shape == (6, 7) and frame0['points'].shape[1] == 4


def test_category_mapping():
    assert tracking_name('vehicle.car') == 'car'
    assert tracking_name('vehicle.bus.bendy') == tracking_name('vehicle.bus.rigid') == 'bus'
    for sub in ('adult', 'child', 'construction_worker', 'police_officer'):
        assert tracking_name(f'human.pedestrian.{sub}') == 'pedestrian'
    # as in the SOT literature, these are not tracked as pedestrians
    for sub in ('wheelchair', 'stroller', 'personal_mobility'):
        assert tracking_name(f'human.pedestrian.{sub}') == f'human.pedestrian.{sub}'
    assert tracking_name('vehicle.construction') == 'vehicle.construction'


def test_points_in_global_frame_match_the_scene(world):
    ds = make(world, 'train', 'global')
    for frame in ds.frame_ids('tiny-0001'):
        points = ds.get_points('tiny-0001', frame)
        expected = world.global_points[('tiny-0001', frame)]
        assert points.dtype == np.float32 and points.shape == expected.shape and points.shape[1] == 4
        np.testing.assert_allclose(points[:, :3], expected[:, :3], atol=2e-3)
        np.testing.assert_array_equal(points[:, 3], expected[:, 3])  # intensity; the ring index is dropped


def test_points_in_sensor_frame_are_the_file(world):
    ds = make(world, 'train', 'sensor')
    raw = np.fromfile(world.lidar_files[('tiny-0001', 2)], dtype=np.float32).reshape(-1, 5)
    np.testing.assert_array_equal(ds.get_points('tiny-0001', 2), raw[:, :4])


def _expected_sensor_box(world, scene, frame, global_box):
    """The fixture's own maths: centre and heading direction moved by sensor_from_global."""
    m = world.sensor_from_global[(scene, frame)]
    center = m[:3, :3] @ global_box[:3] + m[:3, 3]
    axis = m[:3, :3] @ np.array([np.cos(global_box[6]), np.sin(global_box[6]), 0.0])
    return np.r_[center, global_box[3:6], np.arctan2(axis[1], axis[0])]


@pytest.mark.parametrize('frame', FRAMES)
def test_converted_boxes(world, frame):
    """Centre, size (dx = l, dy = w, dz = h) and heading of every converted annotation."""
    for split, scene in (('train', 'tiny-0001'), ('val', 'tiny-0002')):
        ds = make(world, split, frame)
        ann = ds.get_annotations(scene)
        for (s, _key), obj in world.objects.items():
            if s != scene:
                continue
            inst = ds.nusc.getind('instance', obj['instance_token'])
            for k, f in enumerate(obj['frames']):
                (row,) = np.flatnonzero((ann['obj_ids'] == inst) & (ann['frames'] == f))
                want = obj['boxes'][k] if frame == 'global' else _expected_sensor_box(world, scene, f, obj['boxes'][k])
                got = ann['boxes'][row]
                np.testing.assert_allclose(got[:6], want[:6], atol=1e-6)
                assert abs(limit_period(got[6] - want[6])) < 1e-6


@pytest.mark.parametrize('frame', FRAMES)
def test_scan_points_land_in_their_boxes(world, frame):
    """Every annotation holds exactly its num_lidar_pts points of the converted scan (points
    placed in global coordinates, stored in the sensor frame); ground points are in none."""
    for split in ('train', 'val'):
        ds = make(world, split, frame)
        for seq in ds.sequences:
            ann = ds.get_annotations(seq)
            for f in ds.frame_ids(seq):
                keep = ann['frames'] == f
                inside = points_in_boxes_mask(ds.get_points(seq, f), ann['boxes'][keep])
                np.testing.assert_array_equal(inside.sum(axis=0), ann['num_points'][keep])
                assert inside.any(axis=1).sum() == ann['num_points'][keep].sum()


@pytest.mark.parametrize('frame', FRAMES)
def test_probe_points_inside_and_outside(world, frame):
    """A global point inside car_a (near its length end) lands inside the converted box and
    one beside it (inside only if length and width were swapped) stays outside."""
    ds = make(world, 'train', frame)
    inst = ds.nusc.getind('instance', world.objects[('tiny-0001', 'car_a')]['instance_token'])
    ann = ds.get_annotations('tiny-0001')
    (row,) = np.flatnonzero((ann['obj_ids'] == inst) & (ann['frames'] == 0))
    box = ann['boxes'][row]
    probes = np.stack([world.probes['inside'], world.probes['outside']])
    if frame == 'sensor':
        m = world.sensor_from_global[('tiny-0001', 0)]
        probes = probes @ m[:3, :3].T + m[:3, 3]
    assert points_in_box(probes, box).tolist() == [True, False]
    swapped = box.copy()
    swapped[[3, 4]] = box[[4, 3]]
    assert points_in_box(probes, swapped).tolist() == [False, True]
    # the same two points as read back from the scan file (the last point is the outside probe)
    points = ds.get_points('tiny-0001', 0)
    assert points_in_box(points[[0, -1]], box).tolist() == [True, False]


def _sot_cfg(**overrides):
    from pcdet_sot.config import cfg_from_yaml_file
    cfg = cfg_from_yaml_file(REPO / 'cfgs' / 'dataset_configs' / 'nuscenes_tracking.yaml', EasyDict())
    cfg.update(VERSION=VERSION, SCENES=TINY_SCENES)
    cfg.update(overrides)
    return cfg


def test_eval_tracklets_need_a_point_in_the_first_box(world):
    from pcdet_sot.datasets import SOTDatasetTemplate
    ds = make(world, 'val')
    cfg = _sot_cfg(CATEGORY='car')
    car_c = ds.nusc.getind('instance', world.objects[('tiny-0002', 'car_c')]['instance_token'])
    test_set = SOTDatasetTemplate(cfg, ds, training=False)
    assert len(test_set) == 1 and car_c not in [t.obj_id for t in test_set.tracklets]
    assert ds.first_box_points(test_set[0]) == 30
    train_set = SOTDatasetTemplate(cfg, ds, training=True)
    assert sorted(t.obj_id for t in train_set.tracklets) == sorted([car_c, test_set[0].obj_id])
    assert len(SOTDatasetTemplate(_sot_cfg(CATEGORY='car', EVAL_MIN_FIRST_BOX_POINTS=0), make(
        world, 'val', EVAL_MIN_FIRST_BOX_POINTS=0), training=False)) == 2


def test_evaluation_of_the_previous_box_baseline(world):
    """build_dataloader (test mode) -> tracklets -> the one evaluation loop with the
    'keep the first box' tracker; the numbers equal those of the known object motion."""
    from pcdet_sot.datasets import build_dataloader
    from pcdet_sot.tracking.baselines import PreviousBoxTracker
    from pcdet_sot.tracking.evaluator import evaluate
    from pcdet_sot.tracking.metrics import precision_auc, success_auc

    dataset, loader, _ = build_dataloader(_sot_cfg(CATEGORY='all'), batch_size=2, dist=False, workers=0,
                                          training=False, root_path=world.root)
    assert isinstance(dataset.frame_dataset, NuScenesTrackingDataset) and dataset.frame_dataset.split == 'val'
    tracklets = [t for batch in loader for t in batch]
    assert len(tracklets) == 5  # car_c dropped (no point in its first box), the wheelchair is no class
    records, summary, _ = evaluate(PreviousBoxTracker, dataset.frame_dataset, tracklets,
                                   class_names=['car', 'pedestrian', 'truck', 'trailer', 'bus'], show_pbar=False)
    assert len(records) == sum(len(t) for t in tracklets) == 5 + 5 + 3 + 4 + 5

    # keeping the first box of an object moving s metres along its length l: IoU (l - s) / (l + s)
    expected = {}
    for (scene, key), obj in world.objects.items():
        cls = TRACKING_CLASSES.get(obj['category'])
        if scene != 'tiny-0002' or cls is None or obj['num_points'][0] < 1:
            continue
        shift = np.linalg.norm(obj['boxes'][:, :2] - obj['boxes'][0, :2], axis=1)
        length = obj['boxes'][0, 3]
        ious = np.clip(length - shift, 0, None) / (length + shift)
        expected.setdefault(cls, ([], []))
        expected[cls][0].extend(ious)
        expected[cls][1].extend(shift)
    for cls, (ious, distances) in expected.items():
        got = summary['classes'][cls]
        assert got['frames'] == len(ious)
        assert got['success'] == pytest.approx(success_auc(ious), abs=1e-6), cls
        assert got['precision'] == pytest.approx(precision_auc(distances), abs=1e-6), cls
    for cls in ('trailer', 'bus'):  # static objects
        assert summary['classes'][cls]['success'] == pytest.approx(100.0)
        assert summary['classes'][cls]['precision'] == pytest.approx(100.0)
    assert 0 < summary['classes']['car']['success'] < 100 and 0 < summary['classes']['pedestrian']['success'] < 100


def test_training_pairs_from_the_tiny_database(world):
    from pcdet_sot.datasets import build_dataloader
    dataset, loader, _ = build_dataloader(_sot_cfg(CATEGORY='car'), batch_size=2, dist=False, workers=0,
                                          training=True, root_path=world.root, seed=0)
    assert dataset.frame_dataset.split == 'train' and len(dataset) == 8  # 2 cars x 4 keyframes
    batch = next(iter(loader))
    assert batch['batch_size'] == 2 and batch['gt_boxes'].shape == (2, 7)
    assert np.all(np.abs(batch["gt_boxes"][:, :2]) <= 3.2)  # the object is in the search area
    assert batch['search']['voxels'].shape[0] > 20 and batch['template']['voxels'].shape[-1] == 4


def test_training_pairs_through_the_crop_cache(world, tmp_path):
    from pcdet_sot.datasets import build_dataloader
    cfg = _sot_cfg(CATEGORY='car', CROP_CACHE={'ENABLED': True, 'PATH': str(tmp_path / 'cache')})
    dataset, loader, _ = build_dataloader(cfg, batch_size=4, dist=False, workers=0, training=True,
                                          root_path=world.root, seed=0)
    batch = next(iter(loader))
    assert batch['gt_boxes'].shape == (4, 7) and np.all(np.abs(batch['gt_boxes'][:, :2]) <= 3.2)
    assert list((tmp_path / 'cache').rglob('*.npy'))


@pytest.mark.parametrize('cls,tracklets', [('car', 1), ('pedestrian', 1), ('truck', 1), ('trailer', 1), ('bus', 1)])
def test_nuscenes_model_configs_build_on_the_tiny_database(world, cls, tracklets):
    """The data side of cfgs/nuscenes_models/pillartrack_<class>.yaml (category names, ranges,
    pillar grids) on the tiny database."""
    from pcdet_sot.config import cfg_from_yaml_file
    from pcdet_sot.datasets import build_dataloader
    path = REPO / 'cfgs' / 'nuscenes_models' / f'pillartrack_{cls}.yaml'
    if not path.is_file():
        pytest.skip(f'{path} not in this checkout')
    cfg = cfg_from_yaml_file(path, EasyDict())
    cfg.DATA_CONFIG.update(VERSION=VERSION, SCENES=TINY_SCENES)
    dataset, _, _ = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False, root_path=world.root)
    assert len(dataset) == tracklets and dataset.tracklets[0].category == cls
    assert np.all(dataset.processor.grid_size[:2] > 0)


def test_corrupt_missing_and_nan_scans_name_the_file(devkit, tmp_path):
    world = write_tiny_nuscenes(tmp_path)
    ds = make(world, 'train')
    path = world.lidar_files[('tiny-0001', 1)]
    path.write_bytes(b'\0' * 21)
    with pytest.raises(ValueError, match='not a multiple of 20') as err:
        ds.get_points('tiny-0001', 1)
    assert str(path) in str(err.value)
    scan = np.ones((3, 5), dtype=np.float32)
    scan[1, 2] = np.nan
    scan.tofile(path)
    with pytest.raises(ValueError, match='non-finite') as err:
        ds.get_points('tiny-0001', 1)
    assert str(path) in str(err.value)
    path.unlink()
    with pytest.raises(FileNotFoundError, match='missing') as err:
        ds.get_points('tiny-0001', 1)
    assert str(path) in str(err.value)
    assert ds.get_points('tiny-0001', 0).shape[1] == 4  # the other frames still read


def test_broken_annotation_chain_raises(devkit, tmp_path):
    world = write_tiny_nuscenes(tmp_path, break_chain='car_d')
    with pytest.raises(ValueError, match='tiny-0002.*instance chains reach'):
        make(world, 'val').get_annotations('tiny-0002')


def test_config_errors(world):
    with pytest.raises(KeyError, match="unknown split 'test'.*train, val"):
        make(world, 'test')
    with pytest.raises(KeyError, match='scene-0061'):
        NuScenesTrackingDataset(tiny_cfg(SCENES={'val': ['tiny-0002', 'scene-0061']}), split='val',
                                root_path=world.root)
    with pytest.raises(ValueError, match="COORDINATE_FRAME 'ego'.*global, sensor"):
        make(world, 'val', 'ego')
    with pytest.raises(FileNotFoundError, match='v1.0-trainval'):
        NuScenesTrackingDataset(tiny_cfg(VERSION='v1.0-trainval'), split='val', root_path=world.root)
    with pytest.raises(KeyError, match="scene 'tiny-0001' is not in split 'val'"):
        make(world, 'val').get_annotations('tiny-0001')
    with pytest.raises(KeyError, match='keyframes 0..4'):
        make(world, 'val').get_points('tiny-0002', 5)


def test_official_splits(devkit):
    from nuscenes.utils.splits import create_splits_scenes

    from pcdet_sot.datasets.nuscenes.nuscenes_tracking_dataset import split_scenes
    official = create_splits_scenes()
    assert split_scenes(EasyDict(), 'v1.0-mini', 'train') == official['mini_train']
    assert split_scenes(EasyDict(), 'v1.0-mini', 'val') == official['mini_val']
    val = split_scenes(EasyDict(), 'v1.0-trainval', 'val')
    assert len(val) == 150 and len(split_scenes(EasyDict(), 'v1.0-trainval', 'train')) == 700
    assert split_scenes(EasyDict(SCENES=TINY_SCENES), 'v1.0-trainval', 'val') == ['tiny-0002']


def test_registered_in_dataset_family():
    from pcdet_sot.registry import get_module
    assert get_module('DATASET', 'NuScenesTrackingDataset') is NuScenesTrackingDataset


def test_constructor_without_devkit_says_how_to_install(monkeypatch, tmp_path):
    from pcdet_sot.datasets.nuscenes import require_devkit
    require_devkit.cache_clear()
    for name in [m for m in sys.modules if m == 'nuscenes' or m.startswith('nuscenes.')] + ['nuscenes']:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(ImportError, match=r'pip install -e \.\[nuscenes\]'):
        NuScenesTrackingDataset(tiny_cfg(), split='val', root_path=tmp_path)
    require_devkit.cache_clear()


def test_package_imports_without_devkit():
    """A fresh interpreter: importing the package and the registry does not import the devkit;
    with the devkit made unimportable, building the dataset raises the install hint."""
    script = textwrap.dedent("""
        import sys
        import pcdet_sot, pcdet_sot.datasets
        from pcdet_sot.registry import get_module, list_modules
        assert not [m for m in sys.modules if m == 'nuscenes' or m.startswith('nuscenes.')], 'devkit imported'
        sys.modules['nuscenes'] = None
        assert 'NuScenesTrackingDataset' in list_modules()['DATASET']
        cls = get_module('DATASET', 'NuScenesTrackingDataset')
        try:
            cls({'VERSION': 'v1.0-mini'}, split='val', root_path='/nonexistent')
        except ImportError as err:
            print('IMPORT_ERROR:', err)
    """)
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert 'IMPORT_ERROR:' in out.stdout and INSTALL_HINT in out.stdout
