"""On-disk cache of per-object, per-frame point regions for fast training epochs.

A training pair only needs the points near its object, so the first time (sequence, object,
frame) is used, the axis-aligned square column of ``half_extent`` metres (all heights) around
the object's centre is cut from the scan and saved as one small ``.npy`` file; later epochs load
that file instead of the whole scan. Files are written atomically (temp file + rename), so
DataLoader workers can fill the cache concurrently. The folder is keyed by the region size;
delete it when the data under DATA_PATH change.
"""
import os
from pathlib import Path

import numpy as np

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.datasets.processor.crop import crop_axis_aligned


class CropCache:
    def __init__(self, path, half_extent, frame_dataset):
        path = Path(path).expanduser()
        self.half_extent = float(half_extent)
        self.dir = (path if path.is_absolute() else ROOT_DIR / path) / f'region_{self.half_extent:.3f}m'
        self.frame_dataset = frame_dataset

    def file(self, seq, obj_id, frame):
        return self.dir / str(seq) / f'{obj_id}_{int(frame):06d}.npy'

    def region(self, seq, obj_id, frame, center_xy):
        """World points with ``|x - cx|, |y - cy| < half_extent`` of one frame."""
        path = self.file(seq, obj_id, frame)
        if path.is_file():
            return np.load(path)
        scan = self.frame_dataset.get_points(seq, frame)
        h = self.half_extent
        points = crop_axis_aligned(scan, (center_xy[0] - h, center_xy[1] - h, -np.inf),
                                   (center_xy[0] + h, center_xy[1] + h, np.inf))
        if scan.shape[0]:  # a missing scan is not cached: it may appear later
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f'{path.stem}.{os.getpid()}.tmp')
            with open(tmp, 'wb') as f:
                np.save(f, points)
            os.replace(tmp, path)
        return points
