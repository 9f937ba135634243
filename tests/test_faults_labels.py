"""Bad KITTI labels, calibrations and splits fail at read time naming the file and the line
(issue 15, item 6); KITTI's own DontCare placeholders keep reading."""
import numpy as np
import pytest
from easydict import EasyDict

from pcdet_sot.datasets import build_dataloader
from pcdet_sot.datasets.kitti import KittiTrackingDataset
from pcdet_sot.datasets.kitti.reader import KittiFormatError, read_calib, read_tracking_labels
from pcdet_sot.datasets.synthetic.calib import format_calibration, make_calibration
from pcdet_sot.datasets.tracklets import build_tracklets
from pcdet_sot.tracking.baselines import build_baseline
from pcdet_sot.tracking.evaluator import evaluate

DONTCARE = '0 -1 DontCare -1 -1 -10.0 219.3 188.4 245.5 218.5 -1000.0 -1000.0 -1000.0 -10.0 -1.0 -1.0 -1.0'


def car_line(frame, h=1.5, w=1.6, length=3.9, x='1.0', ry='0.2'):
    return f'{frame} 7 Car 0 0 -1.5 100.0 120.0 200.0 220.0 {h} {w} {length} {x} 1.7 10.0 {ry}'


def make_tree(root, label_lines, frames_with_scans=()):
    """A KITTI tracking folder with sequence 0000: the given label lines, a synthetic
    calibration and a scan for each frame in ``frames_with_scans``."""
    for sub in ('label_02', 'calib', 'velodyne/0000'):
        (root / sub).mkdir(parents=True, exist_ok=True)
    (root / 'label_02' / '0000.txt').write_text(''.join(line + '\n' for line in label_lines))
    (root / 'calib' / '0000.txt').write_text(format_calibration(make_calibration(np.random.default_rng(0))))
    rng = np.random.default_rng(1)
    for frame in frames_with_scans:
        rng.uniform(-20, 20, (500, 4)).astype(np.float32).tofile(root / 'velodyne' / '0000' / f'{frame:06d}.bin')
    return root


def dataset_cfg(root, category='Car'):
    return EasyDict(DATASET='KittiTrackingDataset', DATA_PATH=str(root), CATEGORY=category,
                    SPLITS={'train': [0], 'test': [0]}, POINT_CLOUD_RANGE=[-3.2, -3.2, -3.0, 3.2, 3.2, 1.0],
                    DATA_PROCESSOR={'VOXEL_SIZE': [0.2, 0.2, 4.0], 'MAX_POINTS_PER_VOXEL': 32,
                                    'MAX_NUMBER_OF_VOXELS': {'train': 1024, 'test': 1024}})


def read(root):
    return read_tracking_labels(root / 'label_02' / '0000.txt', read_calib(root / 'calib' / '0000.txt'))


@pytest.mark.fault('error')
@pytest.mark.parametrize('value', ['nan', 'NaN', 'inf', '-inf'])
@pytest.mark.parametrize('column', ['x', 'ry'])
def test_non_finite_label_values_name_file_and_line(tmp_path, value, column):
    """Bad input: NaN / inf as the x or the rotation of a Car in line 3 of a label file.
    Expected: KittiFormatError naming the file, line 3 and NaN or inf (today: NaN boxes)."""
    lines = [DONTCARE, car_line(0), car_line(1, **{column: value})]
    root = make_tree(tmp_path, lines)
    with pytest.raises(KittiFormatError, match=r'0000\.txt, line 3: the label holds NaN or inf'):
        read(root)


@pytest.mark.fault('error')
@pytest.mark.parametrize('size', [dict(h=0.0), dict(w=-1.6), dict(length=0)])
def test_non_positive_sizes_name_file_and_line(tmp_path, size):
    """Bad input: a Car box with a zero or negative height, width or length in line 2.
    Expected: KittiFormatError naming the file, line 2 and the size (today: read, and Success
    silently drops); the same file with DontCare's -1 sizes reads."""
    root = make_tree(tmp_path, [car_line(0), car_line(1, **size), DONTCARE])
    with pytest.raises(KittiFormatError, match=r'0000\.txt, line 2: Car box size h, w, l = .* is not positive'):
        read(root)
    make_tree(tmp_path, [car_line(0), car_line(1), DONTCARE])
    assert [lb.frame for lb in read(root)] == [0, 1]


@pytest.mark.fault('error')
def test_non_utf8_bytes_name_file_and_line(tmp_path):
    """Bad input: a Latin-1 byte (0xe9) in line 2 of a label file and in line 5 of a calibration.
    Expected: KittiFormatError naming the file, the line and the byte (today: a bare
    UnicodeDecodeError)."""
    root = make_tree(tmp_path, [car_line(0), car_line(1)])
    label = root / 'label_02' / '0000.txt'
    label.write_bytes(label.read_bytes().replace(b'Car', b'Caf\xe9', 2).replace(b'Caf\xe9', b'Car', 1))
    with pytest.raises(KittiFormatError, match=r'0000\.txt, line 2: byte 0xe9 at column 8 is not UTF-8'):
        read(root)
    calib = root / 'calib' / '0000.txt'
    lines = calib.read_bytes().splitlines(keepends=True)
    lines[4] = b'R_r\xe9ct' + lines[4][6:]
    calib.write_bytes(b''.join(lines))
    with pytest.raises(KittiFormatError, match=r'calib/0000\.txt, line 5: byte 0xe9 at column 4 is not UTF-8'):
        read_calib(calib)


@pytest.mark.fault('error')
def test_nan_in_the_calibration_names_the_key(tmp_path):
    """Bad input: one NaN among the Tr_velo_cam values (line 6 of the calibration).
    Expected: KittiFormatError naming the file, line 6 and the key (today: NaN boxes, then
    "are the scans present?" deep in training)."""
    root = make_tree(tmp_path, [car_line(0)])
    calib = root / 'calib' / '0000.txt'
    lines = calib.read_text().splitlines()
    values = lines[5].split()
    values[3] = 'nan'
    lines[5] = ' '.join(values)
    calib.write_text('\n'.join(lines) + '\n')
    with pytest.raises(KittiFormatError, match=r"0000\.txt, line 6: key 'Tr_velo_cam' holds NaN or inf"):
        read_calib(calib)


def test_dontcare_placeholders_keep_reading(tmp_path):
    """Input: KITTI's DontCare lines (-1 sizes, -1000 positions, -10 rotation) around two Cars.
    Expected: read without error, the DontCare lines dropped, the Cars kept."""
    root = make_tree(tmp_path, [DONTCARE, car_line(0), DONTCARE.replace('0 -1', '1 -1', 1), car_line(1)])
    labels = read(root)
    assert [(lb.frame, lb.type) for lb in labels] == [(0, 'Car'), (1, 'Car')]
    assert np.isfinite(np.stack([lb.box_lidar for lb in labels])).all()


@pytest.mark.fault('error')
def test_evaluation_of_a_split_without_scans_is_an_error(tmp_path):
    """Bad input: a test split whose labels are there but whose velodyne folder is empty.
    Expected: evaluate raises naming the split and the data path (today: a table of numbers
    computed on empty clouds); with one scan present it runs."""
    root = make_tree(tmp_path, [car_line(k) for k in range(4)])
    frames = KittiTrackingDataset(dataset_cfg(root), split='test')
    tracklets = build_tracklets(frames, 'Car')
    with pytest.raises(ValueError, match=rf"no scans to evaluate on: all 4 frames .* split 'test' at {root}"):
        evaluate(lambda: build_baseline('previous'), frames, tracklets, show_pbar=False)
    make_tree(tmp_path, [car_line(k) for k in range(4)], frames_with_scans=[2])
    frames = KittiTrackingDataset(dataset_cfg(root), split='test')
    records, _, _ = evaluate(lambda: build_baseline('previous'), frames, tracklets, show_pbar=False)
    assert [r['num_points'] for r in records] == [0, 0, 500, 0]


@pytest.mark.fault('error')
def test_empty_training_set_names_split_and_path(tmp_path):
    """Bad input: training Pedestrians on a split that has only Cars.
    Expected: a ValueError naming the category, the split and the path (today: a run with no
    iterations that exits 0)."""
    root = make_tree(tmp_path, [car_line(k) for k in range(4)], frames_with_scans=range(4))
    with pytest.raises(ValueError, match=rf"empty training set: no Pedestrian frames in KittiTrackingDataset "
                                         rf"split 'train' at {root}"):
        build_dataloader(dataset_cfg(root, 'Pedestrian'), batch_size=1, dist=False, training=True)
