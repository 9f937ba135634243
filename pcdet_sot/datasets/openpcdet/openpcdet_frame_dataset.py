"""An OpenPCDet detection dataset (a ``DatasetTemplate`` subclass with per-frame infos) as a
:class:`FrameDataset`, so that a team's OpenPCDet data trains and evaluates trackers unchanged.

The OpenPCDet dataset is built by its own class, from its own config, and read through its own
``infos`` list and ``get_lidar``; its augmentation and voxelization are not used (the tracker
crops, augments and pillarizes each template / search pair itself). Frames are grouped into
sequences by an info key, objects by a track-id key. The defaults are Waymo's infos, as
OpenPCDet's ``waymo_utils.process_single_sequence`` writes them:

================ ============================== =======================================
INFO_KEYS entry  default                        meaning
================ ============================== =======================================
SEQUENCE         ``point_cloud.lidar_sequence`` sequence name (str)
FRAME            ``point_cloud.sample_idx``     frame index within the sequence (int)
OBJ_IDS          ``annos.obj_ids``              (K,) track id per object (str or int)
BOXES            ``annos.gt_boxes_lidar``       (K, >=7) LiDAR boxes (first 7 columns used)
NAMES            ``annos.name``                 (K,) class name per object
================ ============================== =======================================

``LIDAR_ARGS`` (default ``[point_cloud.lidar_sequence, point_cloud.sample_idx]``, Waymo's
``get_lidar(sequence_name, sample_idx)``) lists the info keys whose values are passed to the
dataset's ``get_lidar``; a KITTI-style ``get_lidar(idx)`` takes ``[point_cloud.lidar_idx]``.
"""
import importlib
import logging
from pathlib import Path

import numpy as np
from easydict import EasyDict

from pcdet_sot.config_schema import ANY
from pcdet_sot.datasets.frame_dataset import FrameDataset, empty_annotations
from pcdet_sot.datasets.kitti.kitti_tracking_dataset import resolve_data_path

DEFAULT_INFO_KEYS = {
    'SEQUENCE': 'point_cloud.lidar_sequence',
    'FRAME': 'point_cloud.sample_idx',
    'OBJ_IDS': 'annos.obj_ids',
    'BOXES': 'annos.gt_boxes_lidar',
    'NAMES': 'annos.name',
}
DEFAULT_LIDAR_ARGS = ('point_cloud.lidar_sequence', 'point_cloud.sample_idx')
MODES = ('train', 'test')  # an OpenPCDet dataset is built in one of its two modes


def import_dataset_class(dotted):
    """``'pcdet.datasets.WaymoDataset'`` -> the class."""
    module_name, _, attr = str(dotted).rpartition('.')
    if not module_name:
        raise ValueError(f"OPENPCDET_DATASET.CLASS must be a dotted path such as pcdet.datasets.WaymoDataset, "
                         f"got {dotted!r}")
    module = importlib.import_module(module_name)
    if not hasattr(module, attr):
        raise ImportError(f"OPENPCDET_DATASET.CLASS: {module_name} has no {attr}")
    return getattr(module, attr)


def info_value(info, path, where, config_key):
    """``info['a']['b']`` for ``path`` ``'a.b'``; a missing key names the path and the config key."""
    node = info
    for part in path.split('.'):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(f"{where}: the info has no '{path}' (no '{part}'); set OPENPCDET_DATASET.{config_key} "
                           f"to the info key that holds it")
        node = node[part]
    return node


class OpenPCDetFrameDataset(FrameDataset):
    """Config (``DATA_CONFIG``): ``OPENPCDET_DATASET`` with

    - ``CLASS``: dotted path of the OpenPCDet dataset class (e.g. ``pcdet.datasets.WaymoDataset``);
    - ``CONFIG``: its dataset config (the dict its constructor takes as ``dataset_cfg``; e.g.
      ``{_BASE_CONFIG_: /path/to/OpenPCDet/tools/cfgs/dataset_configs/waymo_dataset.yaml}``);
      ``DATA_AUGMENTOR`` is replaced by an empty one;
    - ``CLASS_NAMES``: passed to the constructor as ``class_names``;
    - ``INFO_KEYS`` / ``LIDAR_ARGS``: see the module docstring; ``INFOS_ATTRIBUTE`` (``infos``):
      the attribute that holds the per-frame info list after construction;
    - ``CATEGORIES`` (optional): tracking category -> list of names (default one per
      ``CLASS_NAMES`` entry, plus ``All``).

    Also ``DATA_PATH`` (the dataset's ``root_path``; relative to the repository root unless
    absolute; ``root_path`` overrides it), ``NUM_POINT_FEATURES`` (columns of ``get_lidar`` kept,
    4) and ``EVAL_MIN_FIRST_BOX_POINTS`` (0). ``split`` is the OpenPCDet mode: ``train`` builds
    the dataset with ``training=True``, ``test`` with ``training=False``; its own ``DATA_SPLIT``
    and info files decide which frames that is.
    """
    # CONFIG is the OpenPCDet dataset's own config: its keys are that class's, not ours
    CONFIG_KEYS = {'OPENPCDET_DATASET': {'CLASS': str, 'CONFIG': ANY, 'CLASS_NAMES': [str], 'INFOS_ATTRIBUTE': str,
                                         'INFO_KEYS': {k: str for k in DEFAULT_INFO_KEYS}, 'LIDAR_ARGS': [str],
                                         'CATEGORIES': ANY}}

    def __init__(self, dataset_cfg, split='test', root_path=None, logger=None):
        self.dataset_cfg = dataset_cfg
        self.split = split
        self.logger = logger or logging.getLogger(__name__)
        if split not in MODES:
            raise KeyError(f"OpenPCDetFrameDataset split must be one of {', '.join(MODES)} (the OpenPCDet "
                           f"dataset's modes; its DATA_SPLIT names the files), got '{split}'")
        if 'OPENPCDET_DATASET' not in dataset_cfg:
            raise KeyError("OpenPCDetFrameDataset needs DATA_CONFIG.OPENPCDET_DATASET (CLASS, CONFIG, CLASS_NAMES)")
        opcd = dataset_cfg.OPENPCDET_DATASET
        missing = [k for k in ('CLASS', 'CONFIG', 'CLASS_NAMES') if k not in opcd]
        if missing:
            raise KeyError(f"DATA_CONFIG.OPENPCDET_DATASET lacks {missing}")
        self.info_keys = dict(DEFAULT_INFO_KEYS, **opcd.get('INFO_KEYS', {}))
        unknown = sorted(set(self.info_keys) - set(DEFAULT_INFO_KEYS))
        if unknown:
            raise KeyError(f"OPENPCDET_DATASET.INFO_KEYS: unknown entries {unknown}; valid: {', '.join(DEFAULT_INFO_KEYS)}")
        self.lidar_args = list(opcd.get('LIDAR_ARGS', DEFAULT_LIDAR_ARGS))
        self.num_point_features = int(dataset_cfg.get('NUM_POINT_FEATURES', 4))
        self.eval_min_points = int(dataset_cfg.get('EVAL_MIN_FIRST_BOX_POINTS', 0))
        class_names = list(opcd.CLASS_NAMES)
        self.CATEGORIES = {k: tuple(v) for k, v in opcd.get('CATEGORIES', {}).items()} or \
            dict({name: (name,) for name in class_names}, All=tuple(class_names))

        self.source = str(opcd.CLASS)
        cls = import_dataset_class(opcd.CLASS)
        their_cfg = EasyDict(dict(opcd.CONFIG))
        their_cfg.DATA_AUGMENTOR = EasyDict(DISABLE_AUG_LIST=[], AUG_CONFIG_LIST=[])
        if root_path is None and 'DATA_PATH' in dataset_cfg:
            root_path = resolve_data_path(dataset_cfg.DATA_PATH)
        self.dataset = cls(dataset_cfg=their_cfg, class_names=class_names, training=split == 'train',
                           root_path=Path(root_path) if root_path is not None else None, logger=self.logger)
        attribute = opcd.get('INFOS_ATTRIBUTE', 'infos')
        infos = getattr(self.dataset, attribute, None)
        if not isinstance(infos, list):
            raise TypeError(f"{opcd.CLASS} instance has no list attribute '{attribute}' of per-frame infos "
                            f"(set OPENPCDET_DATASET.INFOS_ATTRIBUTE)")
        if not callable(getattr(self.dataset, 'get_lidar', None)):
            raise TypeError(f"{opcd.CLASS} has no get_lidar method")
        self._frames = self._index(infos)
        self._annotations = {}

    def _where(self, seq, frame):
        return f"{self.source} sequence {seq} frame {frame}"

    def _index(self, infos):
        """``{sequence: {frame: info}}``."""
        frames = {}
        for index, info in enumerate(infos):
            where = f"{self.source} info {index}"
            seq = str(info_value(info, self.info_keys['SEQUENCE'], where, 'INFO_KEYS.SEQUENCE'))
            frame = int(info_value(info, self.info_keys['FRAME'], where, 'INFO_KEYS.FRAME'))
            if frame in frames.setdefault(seq, {}):
                raise ValueError(f"{where}: sequence {seq} has frame {frame} twice")
            frames[seq][frame] = info
        return frames

    @property
    def sequences(self):
        return list(self._frames)

    def _check_seq(self, seq):
        if seq not in self._frames:
            raise KeyError(f"sequence {seq!r} is not in the {self.split} infos")

    def frame_ids(self, seq):
        self._check_seq(seq)
        return sorted(self._frames[seq])

    def get_annotations(self, seq):
        """Labels of ``seq``; track ids (Waymo: strings) become integers 0..n-1 per sequence, in sorted order."""
        self._check_seq(seq)
        if seq in self._annotations:
            return self._annotations[seq]
        frames, boxes, ids, names = [], [], [], []
        for frame in self.frame_ids(seq):
            info = self._frames[seq][frame]
            where = self._where(seq, frame)
            frame_names = np.asarray(info_value(info, self.info_keys['NAMES'], where, 'INFO_KEYS.NAMES'))
            if frame_names.size == 0:
                continue
            frame_ids = np.asarray(info_value(info, self.info_keys['OBJ_IDS'], where, 'INFO_KEYS.OBJ_IDS'))
            frame_boxes = np.asarray(info_value(info, self.info_keys['BOXES'], where, 'INFO_KEYS.BOXES'),
                                     dtype=np.float64)
            if frame_boxes.ndim != 2 or frame_boxes.shape[1] < 7 or \
                    not len(frame_names) == len(frame_ids) == len(frame_boxes):
                raise ValueError(f"{where}: {len(frame_names)} names, {len(frame_ids)} track ids and boxes of shape "
                                 f"{frame_boxes.shape}; expected one (>=7,) box and one id per name")
            frames.append(np.full(len(frame_names), frame, dtype=np.int64))
            boxes.append(frame_boxes[:, :7])
            ids.append(frame_ids.astype(str))
            names.append(frame_names.astype(str))
        if not frames:
            ann = empty_annotations()
        else:
            _, int_ids = np.unique(np.concatenate(ids), return_inverse=True)
            ann = dict(frames=np.concatenate(frames), boxes=np.concatenate(boxes),
                       obj_ids=int_ids.astype(np.int64), names=np.concatenate(names))
        self._annotations[seq] = ann
        return ann

    def get_points(self, seq, frame):
        self._check_seq(seq)
        if frame not in self._frames[seq]:
            raise KeyError(f"sequence {seq} has no frame {frame}")
        info = self._frames[seq][frame]
        where = self._where(seq, frame)
        args = [info_value(info, key, where, 'LIDAR_ARGS') for key in self.lidar_args]
        points = np.asarray(self.dataset.get_lidar(*args), dtype=np.float32)
        if points.ndim != 2 or points.shape[1] < self.num_point_features:
            raise ValueError(f"{where}: get_lidar returned shape {points.shape}, need (N, >= NUM_POINT_FEATURES "
                             f"= {self.num_point_features})")
        return points[:, :self.num_point_features]
