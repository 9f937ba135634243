"""One template/search pair from already-read points: the crops, the pillarization and the
collate, shared by the training dataset (``SOTDatasetTemplate``) and the online tracker.

One sample (:meth:`PairProcessor.prepare_sample`) is::

    template / search   dict  voxels (M, P, C) float32, voxel_coords (M, 3) int32 (z, y, x),
                              voxel_num_points (M,) int32
    template_size       (3,)  float32  dx, dy, dz of the reference box
    search_center       (3,)  float32  world offset of the search frame: (x, y, 0), or (x, y, z) with z
                                       the reference height of ``SEARCH_FRAME_Z`` (see PairProcessor)
    search_heading      ()    float32  heading of the reference box in the search frame
    gt_boxes            (7,)  float32  ground truth in the search frame (training only)

:meth:`PairProcessor.collate_batch` turns B samples into the batch_dict of docs/architecture.md.
"""
import numpy as np
import torch

from pcdet_sot.datasets.processor.crop import (crop_search, crop_template, precut_half, search_center_of,
                                               search_window)
from pcdet_sot.datasets.processor.pillarize import Pillarizer, data_info_from_config

BRANCHES = ('template', 'search')  # the two branch dicts of a sample and of the batch_dict
PAIR_KEYS = ('template_size', 'search_center', 'search_heading', 'gt_boxes')
SEARCH_FRAME_Z = ('absolute', 'previous_box')   # DATA_CONFIG.SEARCH_FRAME_Z: the search frame's z origin


class PairProcessor:
    """The pair settings of a DATA_CONFIG: ``POINT_CLOUD_RANGE``, ``DATA_PROCESSOR`` (grid,
    pillar limits of ``training`` or test mode), ``NUM_POINT_FEATURES``, ``TEMPLATE_SCALE`` /
    ``TEMPLATE_OFFSET`` (template crop box ``size * scale + offset``, 1 / 0), ``SEARCH_FRAME_Z``:
    ``absolute`` (the default) keeps LiDAR heights, the range's z bounds are heights;
    ``previous_box`` puts the frame's origin at the reference box's z (the previous box when
    tracking, the ground truth's z jittered by SEARCH_OFFSET's z in training pairs) and the z bounds
    are relative to it: the range moves with the object, and a bias of the network's z adds up
    frame after frame. No data on disk."""

    def __init__(self, data_config, training=False):
        info = data_info_from_config(data_config)
        self.point_cloud_range = info['point_cloud_range']
        self.voxel_size = info['voxel_size']
        self.grid_size = info['grid_size']
        self.num_point_features = info['num_point_features']
        self.training = training
        self.pillarizer = Pillarizer.from_config(data_config, training)
        self.template_scale = float(data_config.get('TEMPLATE_SCALE', 1.0))
        self.template_offset = float(data_config.get('TEMPLATE_OFFSET', 0.0))
        frame_z = data_config.get('SEARCH_FRAME_Z', 'absolute')
        if frame_z not in SEARCH_FRAME_Z:
            raise ValueError(f"DATA_CONFIG.SEARCH_FRAME_Z: {frame_z!r} is not one of {', '.join(SEARCH_FRAME_Z)}")
        self.reference_z = frame_z == 'previous_box'

    def search_center(self, center_xyz):
        """The world offset of the search frame around ``center_xyz`` (:func:`search_center_of`)."""
        return search_center_of(center_xyz, self.reference_z)

    def crop_template(self, points, box):
        """Points in ``box`` (with ``TEMPLATE_SCALE`` / ``TEMPLATE_OFFSET``), canonical frame."""
        return crop_template(points, box, self.template_scale, self.template_offset)

    def crop_search(self, points, center_xyz):
        """Points of the search area around ``center_xyz``, in the frame of :meth:`search_center`."""
        return crop_search(points, center_xyz, self.point_cloud_range, self.reference_z)

    def search_window(self, points, center_xyz, template_size):
        """The scan rows of the search area around ``center_xyz`` and of the template crop of a
        box of ``template_size`` centred anywhere in it (a ScanWindow: a template crop then tests
        only those rows), with the search crop (:meth:`crop_search`) made in the same pass as its
        ``first_crop``."""
        reach = precut_half(np.asarray(template_size, dtype=np.float64) * self.template_scale + self.template_offset)
        return search_window(points, center_xyz, self.point_cloud_range, reach, self.reference_z)

    def prepare_sample(self, template_points, search_points, template_size, search_center, gt_box=None,
                       search_heading=0.0, rng=None):
        """Pillarize already-cropped template (canonical frame) and search (search frame)
        points into one sample (keys in the module docstring). ``rng`` orders the points
        before the pillar limits in training mode; test mode is deterministic."""
        sample = dict(template=self.pillarizer(template_points, rng), search=self.pillarizer(search_points, rng),
                      template_size=np.asarray(template_size, dtype=np.float32).reshape(3),
                      search_center=np.asarray(search_center, dtype=np.float32).reshape(3),
                      search_heading=np.float32(search_heading))
        if gt_box is not None:
            sample['gt_boxes'] = np.asarray(gt_box, dtype=np.float32).reshape(7)
        return sample

    @staticmethod
    def collate_batch(samples):
        """Samples -> batch_dict (docs/architecture.md); other keys become lists."""
        batch_size = len(samples)
        batch = dict(batch_size=batch_size)
        for branch in BRANCHES:
            parts = [s[branch] for s in samples]
            counts = [len(p['voxel_coords']) for p in parts]
            coords = np.empty((sum(counts), 4), dtype=np.int32)   # [sample index, z, y, x]
            coords[:, 0] = np.repeat(np.arange(batch_size), counts)
            if parts:
                np.concatenate([p['voxel_coords'] for p in parts], out=coords[:, 1:], casting='unsafe')
            batch[branch] = dict(voxels=np.concatenate([p['voxels'] for p in parts]),
                                 voxel_num_points=np.concatenate([p['voxel_num_points'] for p in parts]),
                                 voxel_coords=coords, batch_size=batch_size)
        for key in PAIR_KEYS:
            present = [key in s for s in samples]
            if any(present):
                if not all(present):
                    raise KeyError(f"collate_batch: '{key}' is in some samples but not all")
                batch[key] = np.stack([s[key] for s in samples]).astype(np.float32)
        for key in samples[0] if samples else ():
            if key not in batch and key not in BRANCHES:
                batch[key] = [s[key] for s in samples]
        return batch


def load_data_to_device(batch_dict, device):
    """numpy arrays -> torch tensors on ``device`` (floats as float32, integers as int64), in
    place, recursing into the branch dicts; other values are kept. Returns ``batch_dict``."""
    for key, val in batch_dict.items():
        if isinstance(val, dict):
            load_data_to_device(val, device)
        elif isinstance(val, np.ndarray) and val.dtype.kind in 'fiub':
            tensor = torch.from_numpy(np.ascontiguousarray(val))
            if val.dtype.kind == 'f':
                tensor = tensor.float()
            elif val.dtype.kind in 'iu':
                tensor = tensor.long()
            batch_dict[key] = tensor.to(device)
    return batch_dict
