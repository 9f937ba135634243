import logging

import numpy as np
import pytest
from easydict import EasyDict

from kitti_tree import make_kitti_tree
from pcdet_sot.datasets.kitti import KittiFormatError, KittiTrackingDataset, read_calib, read_tracking_labels, \
    read_velodyne
from pcdet_sot.utils.box_utils import boxes_to_corners_3d, points_in_box

SCAN_POINTS = 123397


@pytest.fixture(scope='module')
def calib(kitti_root):
    return read_calib(kitti_root / 'calib' / '0000.txt')


@pytest.fixture(scope='module')
def scan(kitti_root):
    return read_velodyne(kitti_root / 'velodyne' / '0000' / '000000.bin')


def frame0_labels(kitti_root, calib):
    return [lb for lb in read_tracking_labels(kitti_root / 'label_02' / '0000.txt', calib) if lb.frame == 0]


def test_read_velodyne_real_scan(scan):
    assert scan.shape == (SCAN_POINTS, 4) and scan.dtype == np.float32
    assert np.abs(scan[:, :3]).max() < 130 and 0 <= scan[:, 3].min() and scan[:, 3].max() <= 1


def test_truncated_scan_names_the_file(kitti_root, tmp_path):
    broken = tmp_path / '000000.bin'
    broken.write_bytes((kitti_root / 'velodyne' / '0000' / '000000.bin').read_bytes()[:16 * 100 + 7])
    with pytest.raises(KittiFormatError, match=str(broken)):
        read_velodyne(broken)


@pytest.mark.parametrize('bad', [np.nan, np.inf])
def test_non_finite_points_name_the_file(tmp_path, bad):
    points = np.ones((10, 4), dtype=np.float32)
    points[7, 1] = bad
    path = tmp_path / 'nan.bin'
    points.tofile(path)
    with pytest.raises(KittiFormatError, match=r'nan\.bin.*index 7'):
        read_velodyne(path)


def test_both_calib_key_styles_give_the_same_transform(kitti_root, shared_data, calib):
    other = read_calib(shared_data / 'kitti_calib_variants' / '0000_object_keys.txt')
    for name in ('r_rect', 'tr_velo_to_cam', 'p2'):
        np.testing.assert_array_equal(getattr(calib, name), getattr(other, name))
    assert calib.r_rect.shape == (3, 3) and calib.tr_velo_to_cam.shape == (3, 4) and calib.p2.shape == (3, 4)
    cam = np.array([[1.0, 1.5, 10.0, 1.6, 1.7, 4.0, 0.3]])
    np.testing.assert_allclose(calib.boxes_camera_to_lidar(cam), other.boxes_camera_to_lidar(cam))


def test_missing_calib_key_names_file_and_key(kitti_root, tmp_path):
    lines = (kitti_root / 'calib' / '0000.txt').read_text().splitlines()
    broken = tmp_path / 'calib.txt'
    broken.write_text('\n'.join(l for l in lines if not l.startswith('Tr_velo_cam')))
    with pytest.raises(KittiFormatError, match=r'calib\.txt.*Tr_velo_cam / Tr_velo_to_cam'):
        read_calib(broken)


def test_short_calib_row_names_the_line(kitti_root, tmp_path):
    lines = (kitti_root / 'calib' / '0000.txt').read_text().splitlines()
    lines[4] = ' '.join(lines[4].split()[:-1])  # R_rect with 8 values
    broken = tmp_path / 'calib.txt'
    broken.write_text('\n'.join(lines))
    with pytest.raises(KittiFormatError, match=r'calib\.txt, line 5.*8 values'):
        read_calib(broken)


def test_bad_label_line_names_file_and_line(kitti_root, calib, tmp_path):
    lines = (kitti_root / 'label_02' / '0000.txt').read_text().splitlines()
    broken = tmp_path / '0000.txt'
    broken.write_text('\n'.join(lines[:9] + [lines[9] + ' 0.5'] + lines[10:]))  # 18 columns
    with pytest.raises(KittiFormatError, match=r'0000\.txt, line 10: 18 columns'):
        read_tracking_labels(broken, calib)
    cols = lines[9].split()
    broken.write_text('\n'.join(lines[:9] + [' '.join(cols[:3] + ['x'] + cols[4:])] + lines[10:]))
    with pytest.raises(KittiFormatError, match=r'0000\.txt, line 10: non-numeric'):
        read_tracking_labels(broken, calib)


def test_labels_drop_dontcare_and_keep_fields(kitti_root, calib):
    labels = frame0_labels(kitti_root, calib)
    assert [(lb.track_id, lb.type) for lb in labels] == [(0, 'Van'), (1, 'Cyclist'), (2, 'Pedestrian')]
    van = labels[0]
    assert van.occluded == 0 and van.truncated == 0.0
    np.testing.assert_allclose(van.alpha, -1.793451)
    np.testing.assert_allclose(van.bbox, [296.744956, 161.752147, 455.226042, 292.372804])
    np.testing.assert_allclose(van.box_camera, [-4.552284, 1.858523, 13.410495, 2.0, 1.823255, 4.433886, -2.115488])
    np.testing.assert_allclose(van.box_lidar[3:6], [4.433886, 1.823255, 2.0])  # l, w, h
    all_types = {lb.type for lb in read_tracking_labels(kitti_root / 'label_02' / '0000.txt', calib)}
    assert 'DontCare' not in all_types and 'Van' in all_types


def test_lidar_boxes_project_onto_the_2d_boxes(kitti_root, calib):
    """LiDAR box corners, sent back through Tr_velo_to_cam, R_rect and P2, span the annotated
    2D boxes: vertically exactly (rectification and the h/2 lift are right), horizontally the
    projected 3D box encloses the tighter 2D box (heading and size are right)."""
    for lb in frame0_labels(kitti_root, calib):
        corners = boxes_to_corners_3d(lb.box_lidar[None])[0]
        cam = (np.c_[corners, np.ones(8)] @ calib.tr_velo_to_cam.T) @ calib.r_rect.T
        uvw = np.c_[cam, np.ones(8)] @ calib.p2.T
        uv = uvw[:, :2] / uvw[:, 2:3]
        u0, v0 = uv.min(0)
        u1, v1 = uv.max(0)
        v1 = min(v1, 374.0)  # annotated boxes are clipped to the image
        np.testing.assert_allclose([v0, v1], lb.bbox[[1, 3]], atol=1.0, err_msg=lb.type)
        assert u0 <= lb.bbox[0] + 1 and u1 >= lb.bbox[2] - 1, lb.type
        assert (u1 - u0) < 1.5 * (lb.bbox[2] - lb.bbox[0]), lb.type
        if lb.type == 'Van':  # a box-shaped object: its 2D box is the projected 3D box
            np.testing.assert_allclose([u0, u1], lb.bbox[[0, 2]], atol=1.0)


def test_real_boxes_hold_the_real_points(kitti_root, calib, scan):
    boxes = {lb.type: lb.box_lidar for lb in frame0_labels(kitti_root, calib)}
    assert points_in_box(scan, boxes['Van']).sum() > 1000
    assert points_in_box(scan, boxes['Cyclist']).sum() > 700
    assert points_in_box(scan, boxes['Pedestrian']).sum() > 200


def test_dataset_frame_and_missing_scan_warning(kitti_root, tmp_path, caplog):
    root = make_kitti_tree(tmp_path / 'kitti', kitti_root, stand_in_calib=[1])
    cfg = EasyDict(SPLITS={'train': [0, 1]})
    ds = KittiTrackingDataset(cfg, split='train', root_path=root)
    assert ds.sequences == ['0000', '0001']
    frame = ds.get_frame('0000', 0)
    assert frame['points'].shape == (SCAN_POINTS, 4)
    assert frame['names'].tolist() == ['Van', 'Cyclist', 'Pedestrian'] and frame['obj_ids'].tolist() == [0, 1, 2]
    assert frame['boxes'].shape == (3, 7)
    assert 177 in ds.frame_ids('0001') and ds.frame_ids('0000')[0] == 0
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            missing = ds.get_frame('0001', 178)
    assert missing['points'].shape == (0, 4) and missing['points'].dtype == np.float32
    warnings = [r for r in caplog.records if '000178.bin' in r.getMessage()]
    assert len(warnings) == 1


def test_dataset_config_errors(kitti_root, tmp_path):
    with pytest.raises(KeyError, match='valid splits: train, val, test'):
        KittiTrackingDataset(EasyDict(), split='trian', root_path=kitti_root)
    with pytest.raises(FileNotFoundError, match='label_02'):
        KittiTrackingDataset(EasyDict(), split='test', root_path=tmp_path)
    root = make_kitti_tree(tmp_path / 'kitti', kitti_root)
    ds = KittiTrackingDataset(EasyDict(SPLITS={'val': [17]}), split='val', root_path=root)
    with pytest.raises(FileNotFoundError, match=r'calib/0017\.txt'):
        ds.get_annotations('0017')
