"""The frame-level interface between a LiDAR dataset and the tracking code.

A detection-style dataset (KITTI tracking, nuScenes, a synthetic world) implements
:class:`FrameDataset`; tracklets are built from :meth:`FrameDataset.get_annotations` (labels
only) and points are read per frame on demand.
"""
import abc
import logging

import numpy as np


def empty_annotations():
    return dict(frames=np.zeros(0, dtype=np.int64), boxes=np.zeros((0, 7), dtype=np.float64),
                obj_ids=np.zeros(0, dtype=np.int64), names=np.zeros(0, dtype='<U1'))


class FrameDataset(abc.ABC):
    """Frames of the sequences of one split.

    Subclasses set ``CATEGORIES``: tracking category -> tuple of label names it gathers
    (``'All'`` gathers several), and implement :attr:`sequences`, :meth:`frame_ids`,
    :meth:`get_annotations` and :meth:`get_points`.
    """
    CATEGORIES = {}
    #: the DATA_CONFIG keys a subclass reads (pcdet_sot.config_schema); the processor's are
    #: SOTDatasetTemplate.CONFIG_KEYS
    CONFIG_KEYS = {'DATA_PATH': str, 'EVAL_MIN_FIRST_BOX_POINTS': int}

    @property
    @abc.abstractmethod
    def sequences(self):
        """List of sequence ids (str) in the split."""

    @abc.abstractmethod
    def frame_ids(self, seq):
        """Sorted frame ids (int) of sequence ``seq``."""

    @abc.abstractmethod
    def get_annotations(self, seq):
        """All labelled objects of ``seq``, no points: dict of
        ``frames (L,) int``, ``boxes (L, 7) float`` LiDAR boxes, ``obj_ids (L,) int``,
        ``names (L,) str``, one row per object and frame; optionally ``occluded (L,)`` /
        ``truncated (L,)`` (KITTI's label fields), which the tracklets keep."""

    @abc.abstractmethod
    def get_points(self, seq, frame):
        """``(N, C>=4)`` float32 points of one frame (``(0, C)`` when the scan is missing)."""

    def describe(self):
        """Which data this is, for messages: class, split and ``root_path`` where there is one."""
        root = getattr(self, 'root_path', None)
        return f"{type(self).__name__} split '{getattr(self, 'split', '?')}'" + (f' at {root}' if root else '')

    def get_frame(self, seq, frame):
        """dict ``points (N, 4) float32``, ``boxes (K, 7)``, ``obj_ids (K,)``, ``names (K,)``."""
        ann = self.get_annotations(seq)
        keep = ann['frames'] == frame
        return dict(points=self.get_points(seq, frame), boxes=ann['boxes'][keep],
                    obj_ids=ann['obj_ids'][keep], names=ann['names'][keep])

    #: evaluation keeps tracklets with at least this many LiDAR points in the first box
    #: (config ``EVAL_MIN_FIRST_BOX_POINTS``; 0 keeps all, as KITTI's protocol does)
    eval_min_points = 0

    def first_box_points(self, tracklet):
        """LiDAR points inside the tracklet's first box (read from its scan)."""
        from ..utils.box_utils import points_in_box

        return int(points_in_box(self.get_points(tracklet.seq, tracklet.frames[0]), tracklet.boxes[0]).sum())

    def filter_tracklets(self, tracklets, training):
        """The protocol filter over built tracklets: evaluation drops those with fewer than
        :attr:`eval_min_points` points in the first box (nuScenes: 1); training keeps all."""
        if training or self.eval_min_points <= 0:
            return list(tracklets)
        kept = [t for t in tracklets if self.first_box_points(t) >= self.eval_min_points]
        if len(kept) < len(tracklets):
            logger = getattr(self, 'logger', None) or logging.getLogger(__name__)
            logger.info(f"{type(self).__name__} {getattr(self, 'split', '')}: dropped {len(tracklets) - len(kept)} "
                        f"of {len(tracklets)} tracklets with < {self.eval_min_points} LiDAR points in the first box")
        return kept

    def category_names(self, category):
        """Label names gathered by ``category``; unknown categories list the valid ones."""
        if category not in self.CATEGORIES:
            raise KeyError(f"unknown category '{category}' for {type(self).__name__}; "
                           f"valid categories: {', '.join(self.CATEGORIES)}")
        return self.CATEGORIES[category]
