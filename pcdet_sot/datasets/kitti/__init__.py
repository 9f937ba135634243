from pcdet_sot.datasets.kitti.kitti_tracking_dataset import KittiTrackingDataset
from pcdet_sot.datasets.kitti.reader import (Calibration, KittiFormatError, TrackingLabel, read_calib,
                                             read_tracking_labels, read_velodyne)

__all__ = ['KittiTrackingDataset', 'Calibration', 'KittiFormatError', 'TrackingLabel',
           'read_calib', 'read_tracking_labels', 'read_velodyne']
