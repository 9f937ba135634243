"""KITTI replay (pcdet_sot/datasets/synthetic/replay*.py, oxts.py, fidelity.py; tools/make_replay.py,
tools/bench/replay_fidelity.py) on small folders built from the real labels of ../shared/data."""
import json
import shutil

import numpy as np
import pytest
from easydict import EasyDict

from pcdet_sot.datasets.kitti import KittiFormatError, KittiTrackingDataset, read_calib, read_tracking_labels
from pcdet_sot.datasets.synthetic.fidelity import within_goal
from pcdet_sot.datasets.synthetic.oxts import EARTH_RADIUS, lidar_planar_poses, read_imu_to_velo, read_oxts
from pcdet_sot.datasets.synthetic.replay import ReplaySequence, stale_replay_sequences
from pcdet_sot.datasets.synthetic.replay_folder import make_replay, replay_sources
from pcdet_sot.datasets.tracklets import build_tracklets
from pcdet_sot.utils.box_utils import points_in_box
from tool_utils import load_tool

SEQS = (19, 20)
FRAMES = 4


def _tiny_source(dst, kitti_root, seqs=SEQS, frames=FRAMES):
    """``dst/label_02`` with the first ``frames`` frames of the real label files of ``seqs``,
    no calibration of their own."""
    (dst / 'label_02').mkdir(parents=True)
    for seq in seqs:
        lines = (kitti_root / 'label_02' / f'{seq:04d}.txt').read_text().splitlines(keepends=True)
        (dst / 'label_02' / f'{seq:04d}.txt').write_text(''.join(l for l in lines if int(l.split()[0]) < frames))
    return dst


@pytest.fixture(scope='module')
def replayed(kitti_root, tmp_path_factory):
    root = tmp_path_factory.mktemp('replay')
    src = _tiny_source(root / 'src', kitti_root)
    calib = kitti_root / 'calib' / '0000.txt'
    summary = load_tool('make_replay').main(['--kitti', str(src), '--out', str(root / 'out'), '--calib', str(calib)])
    return src, root / 'out', calib, summary


def _tracklets(root, seqs):
    cfg = EasyDict(SPLITS={'test': list(seqs)})
    ds = KittiTrackingDataset(cfg, split='test', root_path=root)
    return ds, build_tracklets(ds, 'All')


def test_replay_round_trips_through_the_kitti_reader(replayed):
    """The replay keeps the real labels byte for byte, renders a scan for every frame, and the
    KITTI reader finds the real tracklets in it."""
    src, out, calib_file, summary = replayed
    assert summary['sequences'] == 2 and summary['frames'] == 2 * FRAMES
    assert summary['no_poses'] == list(SEQS)
    calib = read_calib(calib_file)
    ds, tracklets = _tracklets(out / 'training', SEQS)
    expected = {}
    for seq in SEQS:
        label = src / 'label_02' / f'{seq:04d}.txt'
        assert (out / 'training' / 'label_02' / f'{seq:04d}.txt').read_bytes() == label.read_bytes()
        for lb in read_tracking_labels(label, calib):
            expected.setdefault((f'{seq:04d}', lb.track_id), []).append((lb.frame, lb.box_lidar))
        for k in range(FRAMES):
            assert ds.get_points(f'{seq:04d}', k).shape[0] > 50000
    assert {(t.seq, t.obj_id) for t in tracklets} == set(expected)
    for t in tracklets:
        frames, boxes = zip(*sorted(expected[(t.seq, t.obj_id)], key=lambda fb: fb[0]))
        assert list(t.frames) == list(frames)
        np.testing.assert_allclose(np.asarray(t.boxes), np.stack(boxes), atol=1e-9)
    # the rendered objects stand in their label boxes: most first boxes hold points
    held = [int(points_in_box(ds.get_points(t.seq, t.frames[0]), t.boxes[0]).sum()) for t in tracklets]
    assert np.mean(np.asarray(held) > 0) > 0.6


def test_replay_stamps_and_stale_check(replayed, tmp_path):
    """Each replayed sequence is stamped; a stamp that no longer matches (another replay
    version, changed labels) makes the sequence stale, a missing one says why."""
    _, out, _, _ = replayed
    assert stale_replay_sequences(out, SEQS) == {}
    stamp = json.loads((out / 'training' / 'replay' / '0019.json').read_text())
    assert stamp['num_frames'] == FRAMES and stamp['replay_version'] >= 1
    copy = tmp_path / 'copy'
    shutil.copytree(out, copy)
    label = copy / 'training' / 'label_02' / '0020.txt'
    label.write_text(label.read_text().replace(' Car ', ' Van ', 1))
    (copy / 'training' / 'replay' / '0019.json').unlink()
    stale = stale_replay_sequences(copy, SEQS)
    assert 'labels_sha256' in stale[20] and 'no replay stamp' in stale[19]
    assert stale_replay_sequences(copy, [5]) == {5: 'absent'}


def test_missing_calibration_is_an_error_naming_the_file(kitti_root, tmp_path):
    """A sequence without calib/SSSS.txt and no --calib: error naming the file and the flag."""
    src = _tiny_source(tmp_path / 'src', kitti_root, seqs=(19,))
    with pytest.raises(FileNotFoundError, match=r'calib/0019\.txt.*--calib'):
        make_replay(src, tmp_path / 'out')
    assert not (tmp_path / 'out').exists()
    with pytest.raises(FileNotFoundError, match='label_02'):
        replay_sources(tmp_path / 'nowhere')


def test_existing_output_needs_overwrite(replayed, kitti_root):
    src, out, calib, _ = replayed
    with pytest.raises(FileExistsError, match='overwrite'):
        make_replay(src, out, calib=calib)


def _write_oxts(path, frames, speed=10.0, lat0=49.0, lon0=8.4, heading=np.pi / 2):
    """An ego driving straight at ``speed`` m/s (10 Hz) with yaw ``heading`` (ENU: pi/2 = north)."""
    rows = []
    for k in range(frames):
        d = speed * 0.1 * k
        lat = lat0 + np.degrees(d * np.sin(heading) / EARTH_RADIUS)
        lon = lon0 + np.degrees(d * np.cos(heading) / (EARTH_RADIUS * np.cos(np.radians(lat0))))
        rows.append(' '.join(f'{v:.12f}' for v in [lat, lon, 110.0, 0.0, 0.0, heading] + [0.0] * 24))
    path.write_text('\n'.join(rows) + '\n')


def test_oxts_poses_follow_the_gps(kitti_root, tmp_path):
    """A straight drive north at 10 m/s: the LiDAR moves 1 m per frame along its heading."""
    oxts = tmp_path / 'oxts.txt'
    _write_oxts(oxts, 6)
    poses = lidar_planar_poses(read_oxts(oxts, 6), read_imu_to_velo(kitti_root / 'calib' / '0000.txt'))
    step = np.diff(poses[:, :2], axis=0)
    np.testing.assert_allclose(np.linalg.norm(step, axis=1), 1.0, atol=2e-3)
    np.testing.assert_allclose(np.diff(poses[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.arctan2(step[:, 1], step[:, 0]), poses[1:, 3], atol=0.02)  # drives where it faces
    with pytest.raises(KittiFormatError, match=r'oxts\.txt: 6 poses for 9 frames'):
        read_oxts(oxts, 9)
    no_key = tmp_path / 'calib.txt'
    no_key.write_text('\n'.join(l for l in (kitti_root / 'calib' / '0000.txt').read_text().splitlines()
                                if not l.startswith('Tr_imu')))
    with pytest.raises(KittiFormatError, match='calib.txt: missing calibration key Tr_imu_velo'):
        read_imu_to_velo(no_key)


def test_oxts_keeps_the_scenery_still_in_the_world(kitti_root, tmp_path):
    """With oxts the scenery moves 1 m back per frame in the sensor frame of an ego driving
    1 m per frame; without oxts it stays where it is relative to the sensor."""
    src = _tiny_source(tmp_path / 'src', kitti_root, seqs=(19,), frames=3)
    label = src / 'label_02' / '0019.txt'
    calib = kitti_root / 'calib' / '0000.txt'
    oxts = tmp_path / 'oxts.txt'
    _write_oxts(oxts, 3)
    still = ReplaySequence(label, calib, None, 19, 0)
    moving = ReplaySequence(label, calib, oxts, 19, 0)
    for replay, shift in ((still, 0.0), (moving, 1.0)):
        f0, f1 = replay.frame(0), replay.frame(1)
        s0, s1 = f0.prims[f0.owner < 0], f1.prims[f1.owner < 0]
        assert s0.shape[0] > 10
        common = min(s0.shape[0], s1.shape[0])
        # near scenery is in both frames; match rows by their reflectivity and size (unique per row)
        key0 = {tuple(np.round(r[[4, 5, 8]], 9)): r for r in s0}
        moved = [np.hypot(*(key0[k][1:3] - r[1:3])) for r in s1[:common]
                 if (k := tuple(np.round(r[[4, 5, 8]], 9))) in key0]
        assert len(moved) > 10
        np.testing.assert_allclose(moved, shift, atol=0.01)
        # the objects are the labels of each frame, whatever the poses
        np.testing.assert_allclose(f1.boxes, still.frame(1).boxes)


def test_fidelity_tool_on_the_real_scan(kitti_root, tmp_path):
    """The sim-vs-real table of the shared real scan: the three labelled objects of frame 0
    with both counts, every one within 0.5-2x of the real count, and ground within 0.2 m."""
    tool = load_tool('bench/replay_fidelity')
    results, ok = tool.main(['--kitti', str(kitti_root)])
    assert [(seq, frame) for seq, frame, _ in results] == [(0, 0)]
    boxes = results[0][2]['boxes']
    assert sorted(b['name'] for b in boxes) == ['Cyclist', 'Pedestrian', 'Van']
    assert all(b['real'] > 100 for b in boxes)
    assert ok and all(within_goal(b) for b in boxes)
    assert all(abs(b['ground_real'] - b['ground_replay']) < 0.2 for b in boxes)
    rings = results[0][2]['rings']
    assert sum(r['real'] for r in rings) <= results[0][2]['points'][0]
    assert not within_goal({'real': 100, 'replay': 49, 'ratio': 0.49})
