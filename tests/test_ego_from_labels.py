"""Ego poses from the labels (pcdet_sot/datasets/synthetic/ego_from_labels.py) and the replay's
``ego_poses`` choice (replay.py, replay_folder.py, tools/make_replay.py), on label files made
here from known poses: parked cars, standing and walking people, traffic."""
import json
import logging

import numpy as np
import pytest

from pcdet_sot.datasets.kitti import KittiFormatError
from pcdet_sot.datasets.synthetic.calib import format_calibration, make_calibration
from pcdet_sot.datasets.synthetic.ego_from_labels import kabsch_2d, label_ego_poses
from pcdet_sot.datasets.synthetic.labels import label_lines
from pcdet_sot.datasets.synthetic.replay import ReplaySequence, stale_replay_sequences, write_replay_sequence
from pcdet_sot.datasets.synthetic.scene import FRAME_DT

FRAMES = 60
POS_BOUND_CM = 25.0     # per frame, after 60 frames (47 m driven) with 3 cm / 0.5 deg label noise
HEADING_BOUND_DEG = 0.5
SIZES = {'Car': (4.2, 1.8, 1.6), 'Pedestrian': (0.6, 0.6, 1.75)}


def _true_poses(frames=FRAMES, speed=8.0, yaw_rate=0.15):
    """``(F, 4)`` LiDAR poses of an ego on a left curve, in the first frame's LiDAR frame."""
    poses = np.zeros((frames, 4))
    for k in range(1, frames):
        yaw = poses[k - 1, 3]
        poses[k, :2] = poses[k - 1, :2] + speed * FRAME_DT * np.array([np.cos(yaw), np.sin(yaw)])
        poses[k, 3] = yaw + yaw_rate * FRAME_DT
    return poses


def _objects(static=(), walkers=0, traffic=0):
    """World tracks ``(name, xy (F, 2), heading (F,))``: parked cars at ``static`` world
    positions, pedestrians walking 1.4 m/s across, cars oncoming and overtaking at 8-14 m/s."""
    t = np.arange(FRAMES) * FRAME_DT
    objs = [('Car', np.tile(xy, (FRAMES, 1)), np.full(FRAMES, 0.3 * i)) for i, xy in enumerate(static)]
    for i in range(walkers):
        objs.append(('Pedestrian', np.stack([10.0 + 8 * i + 0 * t, -6 + 1.4 * t], 1), np.full(FRAMES, np.pi / 2)))
    for i in range(traffic):
        v = 10.0 + 2 * i
        if i % 2:  # overtaking on the next lane
            objs.append(('Car', np.stack([5 + (v + 2) * t, 3.5 + 0 * t], 1), np.zeros(FRAMES)))
        else:      # oncoming
            objs.append(('Car', np.stack([60 - v * t, -3.5 + 0 * t], 1), np.full(FRAMES, np.pi)))
    return objs


def _write(tmp_path, objs, poses, noise=(0.03, 0.5), drop_frames=(), seq=7):
    """``(label file, calib file)``: the objects seen from ``poses`` (in front of the sensor,
    within 45 m), labelled with Gaussian noise ``(m, deg)``."""
    calib = make_calibration(np.random.default_rng(seq))
    calib_file = tmp_path / 'calib.txt'
    calib_file.write_text(format_calibration(calib))
    rng = np.random.default_rng([seq, 1])
    lines = []
    for k, (px, py, _, yaw) in enumerate(poses):
        c, s = np.cos(yaw), np.sin(yaw)
        boxes, names, tids = [], [], []
        for tid, (name, xy, head) in enumerate(objs):
            dx, dy = xy[k, 0] - px, xy[k, 1] - py
            x, y = c * dx + s * dy, -s * dx + c * dy
            if k in drop_frames or not (1.0 < x < 45.0 and abs(y) < x + 10):
                continue
            x, y = np.array([x, y]) + rng.normal(0, noise[0], 2)
            l, w, h = SIZES[name]
            boxes.append([x, y, -1.73 + h / 2, l, w, h, head[k] - yaw + np.radians(rng.normal(0, noise[1]))])
            names.append(name)
            tids.append(tid)
        ones = np.ones(len(boxes))
        lines += label_lines(k, np.array(boxes), names, tids, ones, ones, calib)
    lines.append(f'{len(poses) - 1} -1 DontCare -1 -1 -10 -1 -1 -1 -1 -1 -1 -1 -1000 -1000 -1000 -10')
    label_file = tmp_path / f'{seq:04d}.txt'
    label_file.write_text('\n'.join(lines) + '\n')
    return label_file, calib_file


def _to_world(pose, xy):
    """Sensor-frame ``xy (2,)`` of ``pose = [x, y, z, yaw]`` -> the world."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    return pose[:2] + np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def _errors(est, true):
    """Per-frame position error (cm) and heading error (deg)."""
    pos = 100 * np.linalg.norm(est[:, :2] - true[:, :2], axis=1)
    head = np.degrees(np.abs((est[:, 3] - true[:, 3] + np.pi) % (2 * np.pi) - np.pi))
    return pos, head


def _parked(every=11, side=5.0):
    """Parked cars along the ego's curve, one every ``every`` frames (8.8 m), on alternating sides."""
    path = _true_poses(frames=FRAMES + 60)[5::every]
    lat = side * np.where(np.arange(len(path)) % 2, 1.0, -1.0)
    return [tuple(p[:2] + lat[i] * np.array([-np.sin(p[3]), np.cos(p[3])])) for i, p in enumerate(path)]


PARKED = _parked()


def test_label_poses_match_the_true_poses(tmp_path):
    """Noise-free labels give the poses back exactly; with label noise, walkers (14 cm per
    frame: inside the per-step threshold) and traffic outnumbering the parked cars, every
    frame stays within the stated bounds, where a plain least-squares fit over every track is
    metres off."""
    true = _true_poses()
    objs = _objects(PARKED, walkers=3, traffic=6)
    fit = label_ego_poses(*_write(tmp_path, objs, true, noise=(0.0, 0.0)))
    assert fit.reason is None
    np.testing.assert_allclose(fit.poses, true, atol=2e-4)  # the labels' 6 decimals
    label_file, calib_file = _write(tmp_path, objs, true)
    fit = label_ego_poses(label_file, calib_file)
    assert fit.reason is None and fit.poses.shape == (FRAMES, 4)
    pos, head = _errors(fit.poses, true)
    assert pos.max() < POS_BOUND_CM and head.max() < HEADING_BOUND_DEG, (pos.max(), head.max())
    assert np.median(fit.inliers) >= 3
    # the moving tracks are never taken as static, the parked cars almost always are
    labels = [line.split() for line in label_file.read_text().splitlines() if 'DontCare' not in line]
    kinds = np.array([objs[int(p[1])][0] == 'Car' and int(p[1]) < len(PARKED) for p in labels])
    assert not fit.static[~kinds].any() and fit.static[kinds].mean() > 0.9
    # the scenario is hard: least squares over all tracks in both frames is far off
    naive = _naive_poses(label_file, calib_file)
    assert _errors(naive, true)[0].max() > 10 * POS_BOUND_CM


def _naive_poses(label_file, calib_file):
    from pcdet_sot.datasets.kitti import read_calib, read_tracking_labels
    from pcdet_sot.datasets.synthetic import ego_from_labels as efl
    labels = read_tracking_labels(label_file, read_calib(calib_file))
    by = {}
    for lb in labels:
        by.setdefault(lb.frame, {})[lb.track_id] = lb.box_lidar[:2]
    steps = []
    for k in range(1, FRAMES):
        common = sorted(set(by[k]) & set(by[k - 1]))
        theta, t = kabsch_2d(np.array([by[k][i] for i in common]), np.array([by[k - 1][i] for i in common]))
        steps.append([theta, *t])
    return efl._chain(np.array(steps))


def test_a_crowd_walking_together_is_not_the_world(tmp_path):
    """An ego standing still (as in KITTI 0016): ten pedestrians crossing in step outnumber
    four parked cars, three of them close together (a slight turn fits those and the crowd);
    the poses stay at the origin."""
    true = _true_poses(speed=0.0, yaw_rate=0.0)
    t = np.arange(FRAMES) * FRAME_DT
    cars = [(24.8, -19.2), (24.0, -16.3), (24.5, -13.7), (37.1, -0.7)]
    objs = _objects(cars) + [('Pedestrian', np.stack([21.0 - 0.9 * t + 0.3 * (i % 3), 9.0 - 0.9 * t + 0.5 * i], 1),
                              np.full(FRAMES, -2.36)) for i in range(10)]
    fit = label_ego_poses(*_write(tmp_path, objs, true))
    assert fit.reason is None
    pos, head = _errors(fit.poses, true)
    assert pos.max() < POS_BOUND_CM and head.max() < HEADING_BOUND_DEG, (pos.max(), head.max())


def test_creeping_traffic_is_not_the_world(tmp_path):
    """Cars creeping at 1.5-2.5 m/s move 15-25 cm per frame, inside a step's inlier distance:
    over the one-second baseline they are outliers, so four parked cars give the poses."""
    true = _true_poses(speed=0.0, yaw_rate=0.0)
    t = np.arange(FRAMES) * FRAME_DT
    objs = _objects([(15.0, -6.0), (23.0, -6.5), (31.0, -6.0), (20.0, 7.0)])
    objs += [('Car', np.stack([10.0 + 8 * i + v * t, 0 * t + (i % 2) * 3.5], 1), np.zeros(FRAMES))
             for i, v in enumerate((1.5, 2.0, 2.5, 2.0, 1.5))]
    fit = label_ego_poses(*_write(tmp_path, objs, true))
    assert fit.reason is None
    pos, head = _errors(fit.poses, true)
    assert pos.max() < POS_BOUND_CM and head.max() < HEADING_BOUND_DEG, (pos.max(), head.max())


def test_short_gaps_are_bridged_long_ones_fall_back(tmp_path, caplog):
    """A frame without labels is bridged (constant motion); too few parked cars for a stretch:
    no poses, and the replay logs the sequence and why, then fixes the scenery to the sensor."""
    true = _true_poses()
    objs = _objects(PARKED, walkers=1, traffic=2)
    fit = label_ego_poses(*_write(tmp_path, objs, true, drop_frames=(20, 21)))
    assert fit.reason is None and _errors(fit.poses, true)[0].max() < 2 * POS_BOUND_CM
    few = _objects(PARKED[:2], walkers=1, traffic=4)
    label_file, calib_file = _write(tmp_path, few, true)
    fit = label_ego_poses(label_file, calib_file)
    assert fit.poses is None and 'of static tracks, need 3' in fit.reason and str(label_file) in fit.reason
    with caplog.at_level(logging.WARNING, logger='pcdet_sot'):
        replay = ReplaySequence(label_file, calib_file, None, 7, 0, ego_poses='labels')
    assert replay.poses is None and replay.pose_source == 'none'
    assert any('sequence 0007: no ego poses from its labels' in r.getMessage()
               and 'of static tracks, need 3' in r.getMessage() for r in caplog.records)


def test_bad_label_files_are_errors_naming_the_file(tmp_path):
    label_file, calib_file = _write(tmp_path, _objects(PARKED[:4]), _true_poses(frames=5))
    lines = label_file.read_text().splitlines()
    label_file.write_text('\n'.join(lines + [lines[0]]) + '\n')
    with pytest.raises(KittiFormatError, match=r'0007\.txt, frame 0: track \d+ labelled twice'):
        label_ego_poses(label_file, calib_file)
    with pytest.raises(ValueError, match="ego_poses 'gps'"):
        ReplaySequence(label_file, calib_file, None, 7, 0, ego_poses='gps')


def test_replay_with_label_poses_and_its_stamp(tmp_path):
    """The scenery stands still in the world of the label poses; the stamp records the choice
    and a folder rendered one way is stale when asked another; 'auto' writes no key."""
    true = _true_poses(frames=3)
    label_file, calib_file = _write(tmp_path, _objects(PARKED), true, noise=(0.0, 0.0))
    replay = ReplaySequence(label_file, calib_file, None, 7, 0, ego_poses='labels')
    assert replay.pose_source == 'labels'
    f0, f1 = replay.frame(0), replay.frame(1)
    s0, s1 = f0.prims[f0.owner < 0], f1.prims[f1.owner < 0]
    key0 = {tuple(np.round(r[[4, 5, 8]], 9)): r for r in s0}
    pairs = [(key0[k][1:3], r[1:3]) for r in s1 if (k := tuple(np.round(r[[4, 5, 8]], 9))) in key0]
    assert len(pairs) > 10
    # seen from the true poses, each scenery primitive is where it was (it moved in the sensor frame)
    world = [[_to_world(true[f], xy) for f, xy in enumerate(pair)] for pair in pairs]
    np.testing.assert_allclose([w[0] for w in world], [w[1] for w in world], atol=1e-3)
    assert np.median([np.hypot(*(a - b)) for a, b in pairs]) > 0.5
    out = tmp_path / 'out'
    result = write_replay_sequence(out, label_file, calib_file, None, 7, ego_poses='labels')
    assert result['poses'] == 'labels'
    stamp = json.loads((out / 'training' / 'replay' / '0007.json').read_text())
    assert stamp['ego_poses'] == 'labels' and stamp['ego_poses_used'] == 'labels'
    assert stale_replay_sequences(out, [7], ego_poses='labels') == {}
    assert "ego_poses 'labels', asked 'auto'" in stale_replay_sequences(out, [7])[7]
    write_replay_sequence(out, label_file, calib_file, None, 7)
    stamp = json.loads((out / 'training' / 'replay' / '0007.json').read_text())
    assert 'ego_poses' not in stamp and stale_replay_sequences(out, [7]) == {}
    assert "ego_poses 'auto', asked 'none'" in stale_replay_sequences(out, [7], ego_poses='none')[7]
