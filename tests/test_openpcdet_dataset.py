"""Tracking on an OpenPCDet detection dataset: the real WaymoDataset (a DatasetTemplate subclass of
the reference tree) over Waymo-style infos and scans written here, as OpenPCDetFrameDataset;
tools/train.py trains and tools/test.py evaluates on it from the config of docs/plugins.md."""
import pickle
import shlex

import numpy as np
import pytest

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import build_dataloader
from pcdet_sot.datasets.openpcdet import OpenPCDetFrameDataset
from plugin_packages import code_blocks
from reference_pcdet import REPO_ROOT, openpcdet  # noqa: F401  (openpcdet: fixture)
from tool_utils import load_tool
from toy_world import ToyFrames

WAYMO_NAMES = {'Car': 'Vehicle', 'Pedestrian': 'Pedestrian'}
TAG = 'waymo_processed_data_v0_5_0'
DOC = REPO_ROOT / 'docs' / 'plugins.md'


def write_waymo_tree(root, splits, seed=0, drop_ids_at=None):
    """OpenPCDet's Waymo layout from toy worlds: ``ImageSets/<split>.txt``, and per sequence
    ``<TAG>/<seq>/<seq>.pkl`` (infos) and ``NNNN.npy`` scans (x, y, z, intensity, elongation,
    NLZ flag; -1: kept). Returns ``{split: ToyFrames}`` keyed like ``splits`` (``{split: count}``);
    sequence ``s`` of a split is named ``segment-<split>-<s>``. ``drop_ids_at``: (split, s, frame)
    whose info loses ``annos.obj_ids``."""
    worlds = {}
    for k, (split, count) in enumerate(splits.items()):
        world = ToyFrames(num_sequences=count, objects_per_sequence=3, num_frames=10, seed=seed + k)
        worlds[split] = world
        names = []
        for s, seq in enumerate(world.sequences):
            name = f'segment-{split}-{s}'
            names.append(f'{name}.tfrecord')
            folder = root / TAG / name
            folder.mkdir(parents=True)
            ann, infos = world.get_annotations(seq), []
            for frame in world.frame_ids(seq):
                keep = ann['frames'] == frame
                points = world.get_points(seq, frame)
                nlz = np.full((len(points), 1), -1.0, dtype=np.float32)
                nlz[::50] = 1.0  # in a no-label zone: WaymoDataset.get_lidar drops these
                np.save(folder / f'{frame:04d}.npy',
                        np.hstack([points, np.zeros((len(points), 1), np.float32), nlz]))
                annos = {'name': np.array([WAYMO_NAMES[n] for n in ann['names'][keep]]),
                         'obj_ids': np.array([f'{name}-obj{i}' for i in ann['obj_ids'][keep]]),
                         'gt_boxes_lidar': np.hstack([ann['boxes'][keep], np.zeros((keep.sum(), 2))])}
                if drop_ids_at == (split, s, frame):
                    del annos['obj_ids']
                infos.append({'point_cloud': {'lidar_sequence': name, 'sample_idx': frame, 'num_features': 6},
                              'frame_id': f'{name}_{frame:03d}', 'annos': annos})
            with open(folder / f'{name}.pkl', 'wb') as f:
                pickle.dump(infos, f)
        (root / 'ImageSets').mkdir(exist_ok=True)
        (root / 'ImageSets' / f'{split}.txt').write_text('\n'.join(names) + '\n')
    return worlds


@pytest.fixture(scope='module')
def waymo_root(openpcdet, tmp_path_factory):
    root = tmp_path_factory.mktemp('waymo')
    return root, write_waymo_tree(root, {'train': 2, 'val': 1})


def doc_config(tmp_path, data_path):
    """The model config block of docs/plugins.md, written to ``tmp_path``, its DATA_PATH set."""
    text = code_blocks(DOC)['file:pillartrack_waymo_vehicle.yaml']
    assert 'DATA_PATH: data/waymo' in text
    path = tmp_path / 'pillartrack_waymo_vehicle.yaml'
    path.write_text(text.replace('DATA_PATH: data/waymo', f'DATA_PATH: {data_path}'))
    return path


def test_frames_boxes_ids_and_points_come_from_their_dataset(waymo_root, tmp_path):
    root, worlds = waymo_root
    cfg = cfg_from_yaml_file(doc_config(tmp_path, root))
    frames = OpenPCDetFrameDataset(cfg.DATA_CONFIG, split='test')
    from pcdet.datasets import WaymoDataset
    assert type(frames.dataset) is WaymoDataset and frames.dataset.split == 'val'
    world = worlds['val']
    assert frames.sequences == ['segment-val-0']
    seq = world.sequences[0]
    assert frames.frame_ids('segment-val-0') == world.frame_ids(seq)
    ours, truth = frames.get_annotations('segment-val-0'), world.get_annotations(seq)
    order = np.lexsort((truth['obj_ids'], truth['frames']))
    np.testing.assert_array_equal(ours['frames'], truth['frames'][order])
    np.testing.assert_allclose(ours['boxes'], truth['boxes'][order])
    np.testing.assert_array_equal(ours['names'], [WAYMO_NAMES[n] for n in truth['names'][order]])
    np.testing.assert_array_equal(ours['obj_ids'], truth['obj_ids'][order])  # 'obj<i>' strings sort as i < 10
    points = frames.get_points('segment-val-0', 3)
    raw = world.get_points(seq, 3)
    kept = np.ones(len(raw), bool)
    kept[::50] = False
    assert points.shape == (kept.sum(), 4)
    np.testing.assert_allclose(points[:, :3], raw[kept, :3])
    np.testing.assert_allclose(points[:, 3], np.tanh(raw[kept, 3]), rtol=1e-6)  # their get_lidar's tanh

    test_set, _, _ = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False)
    assert {t.category for t in test_set.tracklets} == {'Vehicle'}
    assert len(test_set.tracklets) == len(set(truth['obj_ids'][truth['names'] == 'Car']))


def test_doc_commands_train_and_evaluate_on_it(waymo_root, tmp_path):
    """docs/plugins.md's commands: tools/train.py (SOTDatasetTemplate pairs) and tools/test.py."""
    root, worlds = waymo_root
    cfg_file = doc_config(tmp_path, root)
    lines = [line for line in code_blocks(DOC)['run:track-on-openpcdet-data'].splitlines() if line.strip()]
    assert [shlex.split(line)[:2] for line in lines] == [['python', 'tools/train.py'], ['python', 'tools/test.py']]
    train_args, test_args = (shlex.split(line)[2:] for line in lines)
    fast = ['--output_root', str(tmp_path / 'out')]
    saved, run_dir = load_tool('train').main(
        [a if a != 'pillartrack_waymo_vehicle.yaml' else str(cfg_file) for a in train_args]
        + fast + ['--workers', '0', '--epochs', '1', '--max_iters_per_epoch', '2', '--batch_size', '2'])
    log = next(run_dir.glob('train_*.log')).read_text()
    assert 'OpenPCDetFrameDataset Vehicle: 4 tracklets' in log  # two Car objects in each train sequence
    ckpt = saved[-1]
    args = [str(cfg_file) if a == 'pillartrack_waymo_vehicle.yaml' else str(ckpt) if a.endswith('.pth') else a
            for a in test_args]
    results = load_tool('test').main(args + fast)
    (summary,), = [list(results.values())]
    vehicle = summary['summary']['classes']['Vehicle']
    truth = worlds['val'].get_annotations(worlds['val'].sequences[0])
    assert vehicle['frames'] == int((truth['names'] == 'Car').sum())  # every labelled frame tracked
    assert 0 <= vehicle['success'] <= 100 and summary['category'] == 'Vehicle'


def test_info_without_track_ids_names_the_key(openpcdet, tmp_path):
    root = tmp_path / 'waymo'
    write_waymo_tree(root, {'val': 1}, drop_ids_at=('val', 0, 2))
    cfg = cfg_from_yaml_file(doc_config(tmp_path, root))
    frames = OpenPCDetFrameDataset(cfg.DATA_CONFIG, split='test')
    with pytest.raises(KeyError, match=r"pcdet.datasets.WaymoDataset sequence segment-val-0 frame 2: the info has "
                                       r"no 'annos.obj_ids' \(no 'obj_ids'\); set OPENPCDET_DATASET.INFO_KEYS.OBJ_IDS"):
        frames.get_annotations('segment-val-0')
    with pytest.raises(KeyError, match=r"split must be one of train, test .* got 'val'"):
        OpenPCDetFrameDataset(cfg.DATA_CONFIG, split='val')
