"""nuScenes tracking data on nuscenes-devkit (optional extra: ``pip install -e .[nuscenes]``).

Importing this package does not import the devkit; constructing the dataset does, and raises
an ImportError with the install command when it is missing.
"""
from pcdet_sot.datasets.nuscenes.box_conversion import box_to_lidar, boxes_to_lidar, read_lidar_top
from pcdet_sot.datasets.nuscenes.devkit import INSTALL_HINT, require_devkit
from pcdet_sot.datasets.nuscenes.nuscenes_tracking_dataset import (TRACKING_CLASSES, NuScenesTrackingDataset,
                                                                   tracking_name)

__all__ = ['NuScenesTrackingDataset', 'TRACKING_CLASSES', 'tracking_name', 'box_to_lidar', 'boxes_to_lidar',
           'read_lidar_top', 'INSTALL_HINT', 'require_devkit']
