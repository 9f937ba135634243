"""OpenPCDet detection datasets as frame datasets. Importing this package does not import
OpenPCDet; constructing :class:`OpenPCDetFrameDataset` imports the class its config names."""
from pcdet_sot.datasets.openpcdet.openpcdet_frame_dataset import OpenPCDetFrameDataset

__all__ = ['OpenPCDetFrameDataset']
