"""KITTI tracking training folders (``velodyne/``, ``label_02/``, ``calib/``) as a
:class:`FrameDataset`."""
import logging
from pathlib import Path

import numpy as np

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.config_schema import MapOf
from pcdet_sot.datasets.data_stamps import check_stamps
from pcdet_sot.datasets.frame_dataset import FrameDataset, empty_annotations
from pcdet_sot.datasets.kitti.reader import read_calib, read_tracking_labels, read_velodyne

DEFAULT_DATA_PATH = 'data/kitti_tracking/training'
DEFAULT_SPLITS = {'train': list(range(17)), 'val': [17, 18], 'test': [19, 20]}


def resolve_data_path(data_path):
    """``DATA_PATH`` is relative to the repository root unless absolute."""
    path = Path(data_path).expanduser()
    return path if path.is_absolute() else ROOT_DIR / path


def sequence_name(seq):
    """``3`` or ``'3'`` or ``'0003'`` -> ``'0003'``."""
    text = str(seq)
    if not text.isdigit():
        raise ValueError(f"KITTI tracking sequence ids are integers, got {seq!r}")
    return f'{int(text):04d}'


class KittiTrackingDataset(FrameDataset):
    """One split of a KITTI tracking folder.

    Config keys: ``DATA_PATH`` (default ``data/kitti_tracking/training``, relative to the repo
    root unless absolute; ``root_path`` overrides it), ``SPLITS`` (split -> sequence numbers),
    ``EVAL_MIN_FIRST_BOX_POINTS`` (default 0: every tracklet is evaluated, KITTI's protocol).
    Labels and calibrations are read on first use per sequence; points lazily per frame.
    Generated data (stamps under ``DATA_PATH/synthetic/`` and the like) of another generator
    version is refused when the dataset is built (:mod:`pcdet_sot.datasets.data_stamps`).
    """
    CATEGORIES = {'Car': ('Car',), 'Pedestrian': ('Pedestrian',), 'Van': ('Van',),
                  'Cyclist': ('Cyclist',), 'All': ('Car', 'Pedestrian', 'Van', 'Cyclist')}
    CONFIG_KEYS = {'SPLITS': MapOf([(int, str)])}

    def __init__(self, dataset_cfg, split='test', root_path=None, logger=None):
        self.dataset_cfg = dataset_cfg
        self.split = split
        self.logger = logger or logging.getLogger(__name__)
        self.root_path = Path(root_path) if root_path is not None else \
            resolve_data_path(dataset_cfg.get('DATA_PATH', DEFAULT_DATA_PATH))
        splits = dataset_cfg.get('SPLITS', DEFAULT_SPLITS)
        if split not in splits:
            raise KeyError(f"unknown split '{split}' for KittiTrackingDataset; valid splits: "
                           f"{', '.join(splits)}")
        self._sequences = [sequence_name(s) for s in splits[split]]
        self.eval_min_points = int(dataset_cfg.get('EVAL_MIN_FIRST_BOX_POINTS', 0))
        label_dir = self.root_path / 'label_02'
        if not label_dir.is_dir():
            raise FileNotFoundError(f"KITTI tracking labels not found: {label_dir} "
                                    f"(DATA_PATH / root_path must hold label_02/, calib/, velodyne/)")
        check_stamps(self.root_path, self._sequences, lambda seq: label_dir / f'{seq}.txt')
        self._annotations = {}
        self._calibs = {}
        self._frame_ids = {}
        self._warned_missing = set()

    @property
    def sequences(self):
        return list(self._sequences)

    def _check_seq(self, seq):
        if seq not in self._sequences:
            raise KeyError(f"sequence {seq!r} is not in split '{self.split}' "
                           f"(sequences: {', '.join(self._sequences)})")

    def get_calib(self, seq):
        self._check_seq(seq)
        if seq not in self._calibs:
            path = self.root_path / 'calib' / f'{seq}.txt'
            if not path.is_file():
                raise FileNotFoundError(f"calibration file missing: {path}")
            self._calibs[seq] = read_calib(path)
        return self._calibs[seq]

    def get_labels(self, seq):
        """The :class:`TrackingLabel` records of ``seq`` (DontCare dropped)."""
        self._check_seq(seq)
        path = self.root_path / 'label_02' / f'{seq}.txt'
        if not path.is_file():
            raise FileNotFoundError(f"label file missing: {path}")
        return read_tracking_labels(path, self.get_calib(seq))

    def get_annotations(self, seq):
        """:meth:`FrameDataset.get_annotations` plus the label fields ``occluded (L,) int`` (0-3)
        and ``truncated (L,) float`` (tracking labels: 0, 1, 2)."""
        if seq not in self._annotations:
            labels = self.get_labels(seq)
            if not labels:
                self._annotations[seq] = empty_annotations()
            else:
                self._annotations[seq] = dict(
                    frames=np.array([lb.frame for lb in labels], dtype=np.int64),
                    boxes=np.stack([lb.box_lidar for lb in labels]),
                    obj_ids=np.array([lb.track_id for lb in labels], dtype=np.int64),
                    names=np.array([lb.type for lb in labels]),
                    occluded=np.array([lb.occluded for lb in labels], dtype=np.int64),
                    truncated=np.array([lb.truncated for lb in labels], dtype=np.float64))
        return self._annotations[seq]

    def velodyne_path(self, seq, frame):
        return self.root_path / 'velodyne' / seq / f'{int(frame):06d}.bin'

    def frame_ids(self, seq):
        """Frames with a label or a scan."""
        if seq not in self._frame_ids:
            frames = set(self.get_annotations(seq)['frames'].tolist())
            scan_dir = self.root_path / 'velodyne' / seq
            if scan_dir.is_dir():
                frames.update(int(p.stem) for p in scan_dir.glob('*.bin') if p.stem.isdigit())
            self._frame_ids[seq] = sorted(frames)
        return list(self._frame_ids[seq])

    def get_points(self, seq, frame):
        """Scan of one frame; a missing scan (e.g. sequence 0001 frames 177-180 of the real
        data) is an empty ``(0, 4)`` cloud, with a warning once per file."""
        self._check_seq(seq)
        path = self.velodyne_path(seq, frame)
        if not path.is_file():
            if path not in self._warned_missing:
                self._warned_missing.add(path)
                self.logger.warning(f"scan missing, using an empty point cloud: {path}")
            return np.zeros((0, 4), dtype=np.float32)
        return read_velodyne(path)
