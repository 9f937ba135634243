"""DATA_CONFIG.SEARCH_FRAME_Z: the search frame's z origin at LiDAR height 0 (``absolute``) or at
the reference box's z (``previous_box``), in the crops, the training pairs and the tracker."""
import numpy as np
import pytest
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.processor.crop import crop_search, search_center_of, search_window
from pcdet_sot.datasets.sot_dataset import search_offset
from pcdet_sot.tracking.builder import build_processor
from pcdet_sot.tracking.online_tracker import OnlineTracker
from stand_in_net import CentroidNet, car_box, car_scan

PCR = [-3.2, -3.2, -2.0, 3.2, 3.2, 2.0]


def test_the_search_centre_keeps_z_only_in_the_reference_frame_and_maps_offsets_to_themselves():
    centre = [4.0, -2.0, 0.7]
    np.testing.assert_array_equal(search_center_of(centre), [4.0, -2.0, 0.0])
    np.testing.assert_array_equal(search_center_of(centre, reference_z=True), centre)
    for ref in (False, True):
        offset = search_center_of(centre, ref)
        np.testing.assert_array_equal(search_center_of(offset, ref), offset)


def test_the_reference_search_crop_shifts_z_and_keeps_a_car_above_the_absolute_range():
    centre = np.array([4.0, -2.0, 1.5])   # a car on a rising road: its top at 2.25 m
    points = car_scan(centre)
    rel = crop_search(points, centre, PCR, reference_z=True)
    assert len(rel) == len(points)
    np.testing.assert_allclose(rel[:, :3], points[:, :3] - centre, atol=1e-5)
    # the same bounds as LiDAR heights cut the car at 2 m
    absolute = crop_search(points, centre, PCR)
    assert 0 < len(absolute) < len(points)
    window = search_window(points, centre, PCR, (3.0, 3.0, 1.0), reference_z=True)
    np.testing.assert_array_equal(window.first_crop, rel)


def test_the_processor_names_a_wrong_frame_and_the_jitter_needs_the_reference_frame():
    data = toy_processor_config()
    data.SEARCH_FRAME_Z = 'relative'
    with pytest.raises(ValueError, match="SEARCH_FRAME_Z: 'relative' is not one of absolute, previous_box"):
        build_processor(data)
    pcr = np.asarray(PCR)
    np.testing.assert_array_equal(search_offset(EasyDict(SEARCH_OFFSET=[1.6, 1.6]), pcr, False), [1.6, 1.6, 0.0])
    np.testing.assert_array_equal(search_offset(EasyDict(), pcr, False), [1.6, 1.6, 0.0])
    np.testing.assert_array_equal(search_offset(EasyDict(SEARCH_OFFSET=[1.6, 1.6, 0.4]), pcr, True), [1.6, 1.6, 0.4])
    with pytest.raises(ValueError, match='z jitter .* needs SEARCH_FRAME_Z previous_box'):
        search_offset(EasyDict(SEARCH_OFFSET=[1.6, 1.6, 0.4]), pcr, False)
    with pytest.raises(ValueError, match='SEARCH_OFFSET: \\[1.0\\] has 1 values'):
        search_offset(EasyDict(SEARCH_OFFSET=[1.0]), pcr, True)


def toy_processor_config():
    """The KITTI Car data config (LiDAR heights), with room for the stand-in scans' pillars."""
    data = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking_car.yaml')
    data.DATA_PROCESSOR.MAX_NUMBER_OF_VOXELS = EasyDict(train=2048, test=2048)
    return data


@pytest.mark.parametrize('frame_z', ['absolute', 'previous_box'])
def test_the_tracker_follows_a_climbing_car_only_with_the_reference_frame(frame_z):
    """The car climbs 0.4 m per scan from -0.8 m; the stand-in network puts the box at the mean of
    the search points. In the reference frame the search moves up with the previous box and the
    box follows exactly; with LiDAR heights the range's top (1 m) cuts the car, then loses it."""
    data = toy_processor_config()
    if frame_z == 'previous_box':
        data.SEARCH_FRAME_Z, data.POINT_CLOUD_RANGE = 'previous_box', PCR
    tracker = OnlineTracker(CentroidNet(), build_processor(data), 'first')
    start = np.array([10.0, 5.0, -0.8])
    tracker.init(car_scan(start), car_box(start))
    errors, statuses = [], []
    for k in range(1, 9):
        centre = start + [0.0, 0.0, 0.4 * k]
        box = tracker.track(car_scan(centre, seed=k))
        if frame_z == 'previous_box':
            np.testing.assert_allclose(tracker.search_center(), box[:3])   # the next search: at this box
        errors.append(abs(box[2] - centre[2]))
        statuses.append(tracker.last_status)
    if frame_z == 'previous_box':
        assert statuses == ['ok'] * 8 and max(errors) < 0.05
    else:
        assert statuses[-1] == 'empty_search' and max(errors) > 1.0


def test_training_pairs_in_the_reference_frame_jitter_z_and_keep_the_object(kitti_root, tmp_path):
    """The Van of the real frame: in the reference frame the search centre is the box centre
    jittered by up to SEARCH_OFFSET in x, y and z, so the ground truth's z is within +-oz of 0."""
    from kitti_tree import make_kitti_tree
    from pcdet_sot.datasets import KittiTrackingDataset, SOTDatasetTemplate

    root = make_kitti_tree(tmp_path, kitti_root, first_frame_only=True)
    cfg = cfg_from_yaml_file('cfgs/dataset_configs/kitti_tracking_van.yaml')
    cfg.SPLITS = {'train': [0], 'test': [0]}
    cfg.SEARCH_FRAME_Z, cfg.POINT_CLOUD_RANGE, cfg.SEARCH_OFFSET = 'previous_box', PCR, [1.6, 1.6, 0.4]
    ds = SOTDatasetTemplate(cfg, KittiTrackingDataset(cfg, 'train', root_path=root), training=True, seed=0)
    box = ds.tracklets[0].boxes[0]
    z = []
    for _ in range(16):
        sample = ds[0]
        z.append(sample['gt_boxes'][2])
        np.testing.assert_allclose(sample['search_center'][2] + sample['gt_boxes'][2], box[2], atol=0.06)
    z = np.array(z)   # random scaling (+-5 %) moves z about the search origin by under 2 cm
    assert np.all(np.abs(z) <= 0.4 * 1.05 + 1e-4) and z.std() > 0.1
