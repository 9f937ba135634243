"""nuScenes LIDAR_TOP keyframes as a :class:`FrameDataset`, read through nuscenes-devkit.

A sequence is a scene (its name, e.g. ``scene-0103``), a frame the index of a keyframe
(sample) in its scene. An object id is the index of the devkit ``instance`` record; its labels
are the instance's annotations, chained from ``first_annotation_token`` through
``sample_annotation.next``.

Coordinate frame (``COORDINATE_FRAME``):

* ``global`` (default, as in Open3DSOT and the methods evaluated with it): points are moved
  from the LIDAR_TOP sensor frame to the ego frame (calibrated sensor) and on to the global
  frame (ego pose); boxes are the annotations as stored (global). Static objects keep their
  coordinates from keyframe to keyframe.
* ``sensor``: points stay in the sensor frame of their keyframe; boxes are moved global ->
  ego -> sensor by ``NuScenes.get_sample_data``.
"""
import functools
import logging
from pathlib import Path

import numpy as np

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.config_schema import MapOf
from pcdet_sot.datasets.frame_dataset import FrameDataset, empty_annotations
from pcdet_sot.datasets.nuscenes.box_conversion import (boxes_to_lidar, read_lidar_top, sensor_to_global,
                                                        transform_points)
from pcdet_sot.datasets.nuscenes.devkit import require_devkit

DEFAULT_DATA_PATH = 'data/nuscenes'
DEFAULT_VERSION = 'v1.0-trainval'
LIDAR_CHANNEL = 'LIDAR_TOP'
COORDINATE_FRAMES = ('global', 'sensor')

# nuScenes category -> tracking class (lower case, as nuScenes names its classes), as in the
# LiDAR SOT literature (Open3DSOT and after).
# Pedestrians on wheelchairs / strollers / personal mobility devices are not pedestrians there.
TRACKING_CLASSES = {
    'vehicle.car': 'car',
    'human.pedestrian.adult': 'pedestrian',
    'human.pedestrian.child': 'pedestrian',
    'human.pedestrian.construction_worker': 'pedestrian',
    'human.pedestrian.police_officer': 'pedestrian',
    'vehicle.truck': 'truck',
    'vehicle.trailer': 'trailer',
    'vehicle.bus.bendy': 'bus',
    'vehicle.bus.rigid': 'bus',
}
# split name of the config -> split of create_splits_scenes(), per devkit version
_MINI_SPLITS = {'train': 'mini_train', 'val': 'mini_val'}


def tracking_name(category_name):
    """nuScenes category -> tracking class; categories outside the five keep their name."""
    return TRACKING_CLASSES.get(category_name, category_name)


@functools.lru_cache(maxsize=2)
def load_nuscenes(version, dataroot):
    """One devkit database per (version, dataroot), shared by the splits built in a process."""
    dk = require_devkit()
    table_root = Path(dataroot) / version
    if not table_root.is_dir():
        raise FileNotFoundError(f"nuScenes tables not found: {table_root} (DATA_PATH / root_path must hold "
                                f"the {version}/ folder of JSON tables, samples/ and maps/)")
    return dk.NuScenes(version=version, dataroot=str(dataroot), verbose=False)


def split_scenes(dataset_cfg, version, split):
    """Scene names of ``split``: ``SCENES[split]`` when the config has ``SCENES``, else the
    official lists of ``create_splits_scenes()`` (``train`` / ``val`` of ``v1.0-mini`` are
    ``mini_train`` / ``mini_val``)."""
    if dataset_cfg.get('SCENES') is not None:
        table, name = dataset_cfg.SCENES, split
        where = 'the config key SCENES'
    else:
        table = require_devkit().create_splits_scenes()
        name = _MINI_SPLITS.get(split, split) if version.endswith('-mini') else split
        where = f'create_splits_scenes() for {version}'
    if name not in table:
        raise KeyError(f"unknown split '{split}' for NuScenesTrackingDataset ({where}); valid splits: "
                       f"{', '.join(table)}")
    return [str(s) for s in table[name]]


class NuScenesTrackingDataset(FrameDataset):
    """One split of a nuScenes database (LIDAR_TOP keyframes).

    Config keys: ``DATA_PATH`` (default ``data/nuscenes``, relative to the repo root unless
    absolute; ``root_path`` overrides it), ``VERSION`` (``v1.0-trainval``), ``SCENES``
    (optional split -> scene names, replacing the official splits), ``COORDINATE_FRAME``
    (``global`` or ``sensor``, see the module docstring), ``EVAL_MIN_FIRST_BOX_POINTS``
    (evaluation tracklets whose first annotation has fewer LiDAR points are dropped, 1).

    Labels are built per scene on first use and cached (no points); scans are read per frame.
    ``get_annotations`` adds ``num_points (L,)``, the annotation's ``num_lidar_pts``.
    """
    CATEGORIES = {'car': ('car',), 'pedestrian': ('pedestrian',), 'truck': ('truck',),
                  'trailer': ('trailer',), 'bus': ('bus',),
                  'all': ('car', 'pedestrian', 'truck', 'trailer', 'bus')}
    CONFIG_KEYS = {'VERSION': str, 'SCENES': MapOf([str]), 'COORDINATE_FRAME': str}

    def __init__(self, dataset_cfg, split='val', root_path=None, logger=None):
        require_devkit()  # the install hint, even when a database is already loaded
        self.dataset_cfg = dataset_cfg
        self.split = split
        self.logger = logger or logging.getLogger(__name__)
        if root_path is not None:
            self.root_path = Path(root_path)
        else:
            path = Path(dataset_cfg.get('DATA_PATH', DEFAULT_DATA_PATH)).expanduser()
            self.root_path = path if path.is_absolute() else ROOT_DIR / path
        self.version = str(dataset_cfg.get('VERSION', DEFAULT_VERSION))
        self.coordinate_frame = str(dataset_cfg.get('COORDINATE_FRAME', 'global'))
        if self.coordinate_frame not in COORDINATE_FRAMES:
            raise ValueError(f"unknown COORDINATE_FRAME '{self.coordinate_frame}'; valid: "
                             f"{', '.join(COORDINATE_FRAMES)}")
        self.eval_min_points = int(dataset_cfg.get('EVAL_MIN_FIRST_BOX_POINTS', 1))
        self.nusc = load_nuscenes(self.version, str(self.root_path))

        scenes = {s['name']: s for s in self.nusc.scene}
        self._sequences = split_scenes(dataset_cfg, self.version, split)
        missing = [s for s in self._sequences if s not in scenes]
        if missing:
            raise KeyError(f"split '{split}' names scenes that are not in {self.root_path / self.version}: "
                           f"{', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} "
                           f"({len(missing)} of {len(self._sequences)})")
        self._scene_records = {name: scenes[name] for name in self._sequences}
        self._sample_tokens = {}
        self._annotations = {}

    @property
    def sequences(self):
        return list(self._sequences)

    def _check_seq(self, seq):
        if seq not in self._scene_records:
            raise KeyError(f"scene {seq!r} is not in split '{self.split}' ({len(self._sequences)} scenes, "
                           f"e.g. {', '.join(self._sequences[:5])})")

    def sample_tokens(self, seq):
        """Keyframe (sample) tokens of scene ``seq`` in time order; index = frame id."""
        self._check_seq(seq)
        if seq not in self._sample_tokens:
            scene = self._scene_records[seq]
            tokens, token = [], scene['first_sample_token']
            while token:
                sample = self.nusc.get('sample', token)
                if sample['scene_token'] != scene['token']:
                    raise ValueError(f"scene {seq}: sample {token} belongs to another scene "
                                     f"(sample.next chain leaves the scene)")
                tokens.append(token)
                token = sample['next']
            self._sample_tokens[seq] = tokens
        return self._sample_tokens[seq]

    def frame_ids(self, seq):
        return list(range(len(self.sample_tokens(seq))))

    def lidar_token(self, seq, frame):
        """Token of the LIDAR_TOP ``sample_data`` of keyframe ``frame`` of ``seq``."""
        tokens = self.sample_tokens(seq)
        if not 0 <= int(frame) < len(tokens):
            raise KeyError(f"scene {seq} has keyframes 0..{len(tokens) - 1}, got frame {frame}")
        sample = self.nusc.get('sample', tokens[int(frame)])
        if LIDAR_CHANNEL not in sample['data']:
            raise KeyError(f"scene {seq} keyframe {frame} (sample {sample['token']}) has no {LIDAR_CHANNEL} "
                           f"sample_data; channels: {', '.join(sample['data']) or '(none)'}")
        return sample['data'][LIDAR_CHANNEL]

    def _instance_chains(self, seq):
        """``[(frame, instance index, annotation record)]`` of every instance seen in ``seq``,
        each instance walked from its first annotation through ``next``."""
        frame_of = {token: i for i, token in enumerate(self.sample_tokens(seq))}
        instances, expected = {}, 0
        for token in self.sample_tokens(seq):
            anns = self.nusc.get('sample', token)['anns']
            expected += len(anns)
            for ann_token in anns:
                instances.setdefault(self.nusc.get('sample_annotation', ann_token)['instance_token'], None)
        rows = []
        for inst_token in instances:
            inst_index = self.nusc.getind('instance', inst_token)
            token, last = self.nusc.get('instance', inst_token)['first_annotation_token'], -1
            while token:
                ann = self.nusc.get('sample_annotation', token)
                frame = frame_of.get(ann['sample_token'])
                if frame is None or frame <= last:
                    raise ValueError(f"scene {seq}: annotation {token} of instance {inst_token} is "
                                     f"{'not in this scene' if frame is None else 'out of time order'} "
                                     f"(sample_annotation.next chain)")
                rows.append((frame, inst_index, ann))
                last, token = frame, ann['next']
        if len(rows) != expected:
            raise ValueError(f"scene {seq}: the instance chains reach {len(rows)} annotations but its samples "
                             f"list {expected}")
        rows.sort(key=lambda r: (r[0], r[1]))
        return rows

    def _lidar_boxes(self, seq, rows):
        if self.coordinate_frame == 'global':
            return boxes_to_lidar([self.nusc.get_box(ann['token']) for _, _, ann in rows])
        boxes = np.zeros((len(rows), 7), dtype=np.float64)
        frames = np.array([r[0] for r in rows])
        for frame in np.unique(frames):
            idx = np.flatnonzero(frames == frame)
            tokens = [rows[i][2]['token'] for i in idx]
            _, sensor_boxes, _ = self.nusc.get_sample_data(self.lidar_token(seq, frame), selected_anntokens=tokens)
            boxes[idx] = boxes_to_lidar(sensor_boxes)
        return boxes

    def get_annotations(self, seq):
        self._check_seq(seq)
        if seq not in self._annotations:
            rows = self._instance_chains(seq)
            if not rows:
                ann = empty_annotations()
                ann['num_points'] = np.zeros(0, dtype=np.int64)
            else:
                ann = dict(frames=np.array([r[0] for r in rows], dtype=np.int64),
                           boxes=self._lidar_boxes(seq, rows),
                           obj_ids=np.array([r[1] for r in rows], dtype=np.int64),
                           names=np.array([tracking_name(r[2]['category_name']) for r in rows]),
                           num_points=np.array([r[2]['num_lidar_pts'] for r in rows], dtype=np.int64))
            self._annotations[seq] = ann
        return self._annotations[seq]

    def get_points(self, seq, frame):
        """``(N, 4)`` float32 x, y, z, intensity of the LIDAR_TOP keyframe, in the
        ``COORDINATE_FRAME``. A missing or corrupt file raises, naming it."""
        token = self.lidar_token(seq, frame)
        points = read_lidar_top(self.nusc.get_sample_data_path(token))
        if self.coordinate_frame == 'global':
            sd = self.nusc.get('sample_data', token)
            matrix = sensor_to_global(self.nusc.get('calibrated_sensor', sd['calibrated_sensor_token']),
                                      self.nusc.get('ego_pose', sd['ego_pose_token']))
            points = transform_points(points, matrix)
        return points

    def first_box_points(self, tracklet):
        """``num_lidar_pts`` of the annotation in the tracklet's first frame."""
        ann = self.get_annotations(tracklet.seq)
        row = np.flatnonzero((ann['frames'] == tracklet.frames[0]) & (ann['obj_ids'] == tracklet.obj_id))
        if row.size != 1:
            raise KeyError(f"scene {tracklet.seq}: no single annotation of object {tracklet.obj_id} "
                           f"in frame {tracklet.frames[0]}")
        return int(ann['num_points'][row[0]])
