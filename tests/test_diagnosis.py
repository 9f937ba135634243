"""The diagnosis core (pcdet_sot/tracking/diagnosis.py) on a hand-made results fixture whose bins
and lost causes are known, and tools/diagnose_tracking.py on it and on a tiny KITTI-layout folder."""
import json

import numpy as np
import pytest

from pcdet_sot.tracking import diagnosis
from pcdet_sot.tracking.metrics import success_auc
from tool_utils import load_tool

SIZE = [4.0, 2.0, 1.5]


def gt_at(x, y, heading=0.0):
    return [x, y, -1.0, *SIZE, heading]


def moved(gt, dx=0.0, dy=0.0, dz=0.0, turn=0.0, size=None):
    """``gt`` moved by (dx, dy, dz) in the world, turned by ``turn`` rad, sized ``size``."""
    return [gt[0] + dx, gt[1] + dy, gt[2] + dz, *(size or gt[3:6]), gt[6] + turn]


def track(seq, obj_id, gt, frames):
    """Records of one tracklet: ``frames`` = [(iou, pred_box or None (= the truth), status)] after the
    first frame; the ground truth stays ``gt``; frame numbers start at 10."""
    out = [dict(seq=seq, obj_id=obj_id, frame=10, frame_index=0, pred_box=gt, gt_box=gt, iou=1.0, status='init')]
    for k, (iou, pred, status) in enumerate(frames, 1):
        out.append(dict(seq=seq, obj_id=obj_id, frame=10 + k, frame_index=k, pred_box=pred or gt, gt_box=gt,
                        iou=iou, status=status))
    return out


G1, G2, G3, G4 = gt_at(10, 0), gt_at(30, 0), gt_at(0, 50), gt_at(85, 0)
# A: 1 flips at frame index 2, 2 has an empty search at 1, 3's z is off at 1, 4's size at 1
A = (track('0000', 1, G1, [(0.8, None, 'ok'), (0.05, moved(G1, turn=np.pi), 'ok'), (0.0, None, 'ok')])
     + track('0000', 2, G2, [(0.0, None, 'empty_search'), (0.0, None, 'no_foreground')])
     + track('0001', 5, G3, [(0.09, moved(G3, dz=1.0), 'ok'), (0.2, None, 'ok')])
     + track('0001', 6, G4, [(0.05, moved(G4, size=[8.0, 2.0, 1.5]), 'ok')]))
# B: 1 kept; 2 has IoU 0.1 (not lost) at 1, then the centre 3 m ahead; 3 turned 45 deg at 2; 4 other at 1
B = (track('0000', 1, G1, [(0.7, None, 'ok'), (0.6, None, 'ok'), (0.5, None, 'ok')])
     + track('0000', 2, G2, [(0.1, None, 'ok'), (0.05, moved(G2, dx=3.0), 'ok')])
     + track('0001', 5, G3, [(0.3, None, 'ok'), (0.08, moved(G3, turn=np.radians(45)), 'ok')])
     + track('0001', 6, G4, [(0.02, moved(G4, dx=1.5, dy=0.8, dz=0.6), 'ok')]))
# (points in the box, occluded, truncated) of each frame after the first
ATTR = {('0000', 1, 11): (0, 0, 0), ('0000', 1, 12): (5, 1, 0), ('0000', 1, 13): (60, 2, 1),
        ('0000', 2, 11): (12, 3, 2), ('0000', 2, 12): (0, 0, 0),
        ('0001', 5, 11): (50, 1, 0), ('0001', 5, 12): (9, 1, 0), ('0001', 6, 11): (1, 0, 1)}
ATTRIBUTES = {k: dict(zip(diagnosis.ATTRIBUTES, v)) for k, v in ATTR.items()}


@pytest.fixture(scope='module')
def report():
    return diagnosis.diagnose(A, B, ATTRIBUTES)


def rows_of(report, key):
    return {r['bin']: r for r in report['bins'][key]['rows']}


def check_bins(rows, expected):
    """``expected``: ``{bin: (IoUs of A, IoUs of B)}`` for every bin, in order."""
    assert list(rows) == list(expected)
    for label, (ious_a, ious_b) in expected.items():
        row = rows[label]
        assert row['frames'] == len(ious_a), label
        if not ious_a:
            assert row['mean_iou_a'] is row['success_a'] is None, label
            continue
        assert row['mean_iou_a'] == pytest.approx(np.mean(ious_a))
        assert row['mean_iou_b'] == pytest.approx(np.mean(ious_b))
        assert row['success_a'] == pytest.approx(success_auc(ious_a))
        assert row['success_b'] == pytest.approx(success_auc(ious_b))


def test_frames_after_the_first_are_binned(report):
    assert report['frames'] == 8 and report['tracklets'] == 4
    assert report['overall']['mean_iou_a'] == pytest.approx(1.19 / 8)
    check_bins(rows_of(report, 'distance'), {'0-20': ([0.8, 0.05, 0.0], [0.7, 0.6, 0.5]),
                                             '20-40': ([0, 0], [0.1, 0.05]),
                                             '40-80': ([0.09, 0.2], [0.3, 0.08]), '80+': ([0.05], [0.02])})
    check_bins(rows_of(report, 'points_in_box'), {'0': ([0.8, 0.0], [0.7, 0.05]),
                                                  '1-9': ([0.05, 0.2, 0.05], [0.6, 0.08, 0.02]),
                                                  '10-49': ([0.0], [0.1]), '50+': ([0.0, 0.09], [0.5, 0.3])})
    check_bins(rows_of(report, 'occluded'), {
        '0 fully visible': ([0.8, 0.0, 0.05], [0.7, 0.05, 0.02]),
        '1 partly occluded': ([0.05, 0.09, 0.2], [0.6, 0.3, 0.08]),
        '2 largely occluded': ([0.0], [0.5]), '3 unknown': ([0.0], [0.1])})
    check_bins(rows_of(report, 'truncated'), {
        '0 not truncated': ([0.8, 0.05, 0.0, 0.09, 0.2], [0.7, 0.6, 0.05, 0.3, 0.08]),
        '1 partly truncated': ([0.0, 0.05], [0.5, 0.02]), '2 largely truncated': ([0.0], [0.1])})
    check_bins(rows_of(report, 'frames_since_init'), {'1-10': ([0.8, 0.05, 0.0, 0, 0, 0.09, 0.2, 0.05],
                                                               [0.7, 0.6, 0.5, 0.1, 0.05, 0.3, 0.08, 0.02]),
                                                      '11-50': ([], []), '51+': ([], [])})
    assert rows_of(report, 'distance')['20-40']['success_a'] == pytest.approx(2.5)  # two IoUs 0: the t = 0 step


def test_frames_since_init_bins_count_tracker_steps():
    gt = gt_at(5, 5)
    recs = track('0003', 1, gt, [(0.5, None, 'ok')] * 60)
    attributes = {diagnosis.frame_key(r): dict(points_in_box=3, occluded=0, truncated=0) for r in recs}
    rows = rows_of(diagnosis.diagnose(recs, recs, attributes), 'frames_since_init')
    assert [(label, r['frames']) for label, r in rows.items()] == [('1-10', 10), ('11-50', 40), ('51+', 10)]


def test_lost_tracklets_and_their_causes(report):
    where = {k: [(x['seq'], x['obj_id'], x['frame_index'], x['cause']) for x in report['lost'][k]] for k in 'ab'}
    assert where['a'] == [('0000', 1, 2, 'heading_flip'), ('0000', 2, 1, 'empty_search'), ('0001', 5, 1, 'centre_z'),
                          ('0001', 6, 1, 'size')]
    assert where['b'] == [('0000', 2, 2, 'centre_xy'), ('0001', 5, 2, 'heading'), ('0001', 6, 1, 'other')]
    counts = {k: {c: n for c, n in v.items() if n} for k, v in report['causes'].items()}
    assert counts == {'a': {'heading_flip': 1, 'empty_search': 1, 'centre_z': 1, 'size': 1},
                      'b': {'centre_xy': 1, 'heading': 1, 'other': 1}}
    assert list(report['causes']['a']) == list(diagnosis.CAUSES)
    flip = report['lost']['a'][0]
    assert flip['frame'] == 12 and flip['length'] == 4 and flip['heading_error_deg'] == pytest.approx(180.0)
    assert [x['iou_after'] for x in report['lost']['a']] == [0.0, 0.0, pytest.approx(0.2), None]


def cause(pred, gt, status='ok'):
    return diagnosis.lost_cause(dict(pred_box=pred, gt_box=gt, status=status))[0]


def test_cause_thresholds_and_order():
    gt = gt_at(20, 0, heading=0.4)
    # the status comes first, then the heading, then the centre, z, the size
    assert cause(moved(gt, turn=np.pi), gt, 'no_foreground') == 'no_foreground'
    assert cause(moved(gt, turn=np.pi), gt, 'empty_template') == 'empty_template'
    assert cause(moved(gt, dx=5, turn=np.radians(40)), gt) == 'heading'
    assert cause(moved(gt, turn=np.radians(31)), gt) == 'heading'
    assert cause(moved(gt, turn=np.radians(29)), gt) == 'other'
    assert cause(moved(gt, turn=np.radians(151)), gt) == 'heading_flip'
    assert cause(moved(gt, turn=-np.radians(149)), gt) == 'heading'
    # headings are compared modulo 2 pi: -354 deg is 6 deg
    assert cause(moved(gt, turn=np.radians(-354)), gt) == 'other'
    assert cause(moved(gt, size=[4.0, 2.0, 9.0]), gt) == 'size'
    assert cause(moved(gt, size=[4.0, 2.0, 1.0]), gt) == 'other'   # 1 / 1.5 of the height: not beyond
    assert cause(moved(gt, size=[4.0, 2.0, 0.9]), gt) == 'size'


def test_the_centre_is_judged_in_the_box_frame():
    gt = gt_at(20, 0, heading=np.pi / 2)   # long side along y: 1.5 m in world x is 1.5 m sideways (half width 1)
    assert cause(moved(gt, dx=1.5), gt) == 'centre_xy'
    assert cause(moved(gt, dy=1.5), gt) == 'other'   # 1.5 m along the 4 m length
    assert cause(moved(gt, dz=0.8), gt) == 'centre_z' and cause(moved(gt, dz=0.7), gt) == 'other'


def test_results_of_other_frames_or_data_are_refused():
    with pytest.raises(ValueError, match=r"1 only in A \(first \[\('0001', 6, 11\)\]\)"):
        diagnosis.diagnose(A, B[:-1], ATTRIBUTES)
    other = [dict(r, gt_box=moved(r['gt_box'], dx=0.5)) if r['obj_id'] == 5 else r for r in B]
    with pytest.raises(ValueError, match=r"frame \('0001', 5, 10\).*different data"):
        diagnosis.diagnose(A, other, ATTRIBUTES)
    with pytest.raises(ValueError, match=r'twice'):
        diagnosis.diagnose(A + A[:1], B, ATTRIBUTES)
    with pytest.raises(ValueError, match=r'occluded = 4 cannot be binned \(valid: 0, 1, 2, 3\)'):
        diagnosis.diagnose(A, B, {**ATTRIBUTES, ('0000', 1, 11): dict(points_in_box=0, occluded=4, truncated=0)})
    with pytest.raises(KeyError, match=r"first \('0001', 6, 11\)"):
        diagnosis.diagnose(A, B, {k: v for k, v in ATTRIBUTES.items() if k != ('0001', 6, 11)})


def test_markdown_tables(report):
    tool = load_tool('diagnose_tracking')
    text = tool.format_markdown(report, ('net', 'cv'))
    assert '| 80+ | 1 | 0.050 | 0.020 | 7.5 | 2.5 |' in text
    assert '| 11-50 | 0 | - | - | - | - |' in text
    assert '| cause | net | cv |' in text and '| lost | 4 | 3 |' in text and '| heading_flip | 1 | 0 |' in text
    assert '| 0000 | 1 | 2 / 4 | 0.050 | ok | heading_flip | 180.0 | +0.00, +0.00, +0.00 | 0.000 |' in text
    assert '| 0001 | 5 | 1 / 3 | 0.090 | ok | centre_z | 0.0 | +0.00, +0.00, +1.00 | 0.200 |' in text


def test_the_tool_reads_labels_and_scans_and_writes_its_files(tmp_path):
    """On a tiny KITTI-layout folder: the frames' attributes come from its labels and scans, the
    split from summary.json, and a results file made from other data is refused."""
    from pcdet_sot.datasets.kitti import KittiTrackingDataset
    from pcdet_sot.datasets.synthetic import generate_dataset
    from pcdet_sot.utils.box_utils import points_in_box

    generate_dataset(tmp_path / 'synthetic', num_sequences=1, num_frames=6, seed=0)
    cfg_file = tmp_path / 'data.yaml'
    cfg_file.write_text('DATA_CONFIG:\n  _BASE_CONFIG_: cfgs/dataset_configs/synthetic_kitti_car.yaml\n'
                        f"  DATA_PATH: {tmp_path / 'synthetic' / 'training'}\n  SPLITS: {{val: [0]}}\n")
    frames = KittiTrackingDataset(load_tool('diagnose_tracking').load_cfg(str(cfg_file)).DATA_CONFIG, split='val')
    labels = [lb for lb in frames.get_labels('0000') if lb.type == 'Car']
    first = min(lb.track_id for lb in labels)
    mine = sorted((lb for lb in labels if lb.track_id == first), key=lambda lb: lb.frame)
    recs = [dict(seq='0000', obj_id=first, frame=lb.frame, frame_index=k, pred_box=lb.box_lidar.tolist(),
                 gt_box=lb.box_lidar.tolist(), iou=1.0 if k == 0 else 0.5, status='ok') for k, lb in enumerate(mine)]
    paths = []
    for name in ('a', 'b'):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'results.json').write_text(json.dumps(recs))
        (tmp_path / name / 'summary.json').write_text(json.dumps({'split': 'val'}))
        paths.append(str(tmp_path / name / 'results.json'))
    out, js = tmp_path / 'd.md', tmp_path / 'd.json'
    report = load_tool('diagnose_tracking').main([*paths, '--cfg_file', str(cfg_file), '--out', str(out),
                                                  '--json', str(js)])
    assert report['split'] == 'val' and report['frames'] == len(mine) - 1
    assert json.loads(js.read_text())['bins'] == report['bins']
    assert out.read_text().startswith(f'1 tracklets, {len(mine) - 1} frames')
    points = [int(points_in_box(frames.get_points('0000', lb.frame), lb.box_lidar).sum()) for lb in mine[1:]]
    expected_points = diagnosis.BINNINGS[1].assign(points)
    assert [r['frames'] for r in report['bins']['points_in_box']['rows']] == \
        [int(np.sum(expected_points == i)) for i in range(4)]
    expected_occ = diagnosis.BINNINGS[2].assign([lb.occluded for lb in mine[1:]])
    assert [r['frames'] for r in report['bins']['occluded']['rows']] == \
        [int(np.sum(expected_occ == i)) for i in range(4)]
    shifted = json.dumps([dict(r, gt_box=moved(r['gt_box'], dx=1.0)) for r in recs])
    for name in ('a', 'b'):
        (tmp_path / name / 'results.json').write_text(shifted)
    with pytest.raises(ValueError, match=r"sequence 0000 object .* frame .*is not the label's"):
        load_tool('diagnose_tracking').main([*paths, '--cfg_file', str(cfg_file)])
    (tmp_path / 'b' / 'summary.json').write_text(json.dumps({'split': 'test'}))
    with pytest.raises(ValueError, match=r'different splits'):
        load_tool('diagnose_tracking').main([*paths, '--cfg_file', str(cfg_file)])
