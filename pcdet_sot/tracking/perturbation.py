"""Seeded perturbations of whole tracklets, for robustness evaluation (the paper's PFE vs
PE-PFE table: random scaling 0.8-1.2x, translation +-1.2 m, rotation +-45 deg).

A :class:`SimilarityTransform` ``p -> scale * Rz(rotation) @ p + translation`` acts on the
xyz columns of points (other columns kept) and on boxes (centre moved the same way, size
times ``scale``, heading plus ``rotation``), so a point inside a box stays inside the
transformed box. Scaling and rotation are about the LiDAR origin.

:class:`PerturbedTracklets` is a :class:`~pcdet_sot.datasets.frame_dataset.FrameDataset`
over another one: each tracklet gets one transform, drawn from a generator seeded by
``(seed, sequence, object id)`` (so a subset of tracklets gets the same draws as the full
list), applied to every scan and ground-truth box of that tracklet. Each tracklet becomes
its own sequence key (``'<seq>#<obj_id>'``), so the one evaluator
(:func:`pcdet_sot.tracking.evaluator.evaluate`) runs on it unchanged::

    perturbed = PerturbedTracklets(test_set.frame_dataset, test_set.tracklets, 'rotation', seed=0)
    records, summary, _ = evaluate(make_tracker, perturbed, perturbed.tracklets)

Note: the search area follows the previous prediction in x and y, so a transform that only
moves points in x and y changes the network input by float rounding at most; z (absolute in
the search frame), the heading (rotation) and the scale are what the network sees.
"""
import zlib
from dataclasses import dataclass

import numpy as np

from ..datasets.frame_dataset import FrameDataset
from ..datasets.tracklets import Tracklet
from ..utils.box_utils import limit_period

PERTURBATIONS = ('none', 'scale', 'translation', 'rotation')
SCALE_RANGE = (0.8, 1.2)
MAX_TRANSLATION = 1.2          # metres, per axis
MAX_ROTATION = np.pi / 4       # radians


@dataclass(frozen=True)
class SimilarityTransform:
    """``p -> scale * Rz(rotation) @ p + translation`` (rotation in radians about +z)."""
    scale: float = 1.0
    rotation: float = 0.0
    translation: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f'SimilarityTransform needs a positive finite scale, got {self.scale}')
        if len(self.translation) != 3 or not np.all(np.isfinite(self.translation)):
            raise ValueError(f'SimilarityTransform needs a finite (x, y, z) translation, got {self.translation}')

    @property
    def is_identity(self):
        return self.scale == 1.0 and self.rotation == 0.0 and not any(self.translation)

    def _xyz(self, xyz):
        cos, sin = np.cos(self.rotation), np.sin(self.rotation)
        out = np.empty_like(xyz)
        out[:, 0] = self.scale * (xyz[:, 0] * cos - xyz[:, 1] * sin) + self.translation[0]
        out[:, 1] = self.scale * (xyz[:, 0] * sin + xyz[:, 1] * cos) + self.translation[1]
        out[:, 2] = self.scale * xyz[:, 2] + self.translation[2]
        return out

    def apply_points(self, points):
        """``(N, C>=3)`` points -> transformed copy, same dtype (computed in float64)."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] < 3:
            raise ValueError(f'points must be (N, C>=3), got shape {points.shape}')
        out = np.array(points, copy=True)
        out[:, :3] = self._xyz(points[:, :3].astype(np.float64))
        return out

    def apply_boxes(self, boxes):
        """``(N, 7)`` boxes -> transformed ``(N, 7)`` float64 (heading wrapped to [-pi, pi))."""
        boxes = np.asarray(boxes, dtype=np.float64)
        if boxes.ndim != 2 or boxes.shape[1] != 7:
            raise ValueError(f'boxes must be (N, 7), got shape {boxes.shape}')
        out = boxes.copy()
        out[:, :3] = self._xyz(boxes[:, :3])
        out[:, 3:6] = boxes[:, 3:6] * self.scale
        out[:, 6] = limit_period(boxes[:, 6] + self.rotation) if self.rotation else boxes[:, 6]
        return out


def draw_transform(kind, rng, strength=1.0, translation_axes='xyz'):
    """One random transform of ``kind`` (:data:`PERTURBATIONS`).

    ``strength`` scales the ranges: scale ``U(1 - 0.2 s, 1 + 0.2 s)``, translation
    ``U(+-1.2 s)`` m on each of ``translation_axes``, rotation ``U(+-45 s)`` deg; strength 0
    (or kind ``'none'``) gives the identity. The generator is advanced the same way whatever
    the strength.
    """
    if kind not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation '{kind}'; valid: {', '.join(PERTURBATIONS)}")
    if not (np.isfinite(strength) and strength >= 0):
        raise ValueError(f'perturbation strength must be a finite number >= 0, got {strength}')
    bad_axes = set(translation_axes) - set('xyz')
    if bad_axes or not translation_axes:
        raise ValueError(f"translation_axes must be letters of 'xyz', got {translation_axes!r}")
    if kind == 'scale':
        lo, hi = SCALE_RANGE
        u = rng.uniform(lo - 1.0, hi - 1.0)
        return SimilarityTransform(scale=1.0 + strength * u)
    if kind == 'translation':
        u = rng.uniform(-MAX_TRANSLATION, MAX_TRANSLATION, size=3)
        t = [strength * u[i] if axis in translation_axes else 0.0 for i, axis in enumerate('xyz')]
        return SimilarityTransform(translation=tuple(float(v) for v in t))
    if kind == 'rotation':
        return SimilarityTransform(rotation=float(strength * rng.uniform(-MAX_ROTATION, MAX_ROTATION)))
    return SimilarityTransform()


def tracklet_rng(seed, seq, obj_id):
    """The generator of tracklet ``(seq, obj_id)``: independent of the list it is in."""
    return np.random.default_rng([int(seed), zlib.crc32(f'{seq}/{obj_id}'.encode())])


class PerturbedTracklets(FrameDataset):
    """``frame_dataset`` seen through one random transform per tracklet of ``tracklets``.

    Attributes: ``tracklets`` (the perturbed :class:`Tracklet` list, same order, ``seq`` =
    the tracklet's key), ``transforms`` (one :class:`SimilarityTransform` each). Every
    labelled object of a key's frames (not only the tracked one) is transformed with it.
    """

    def __init__(self, frame_dataset, tracklets, kind, seed=0, strength=1.0, translation_axes='xyz'):
        self.base = frame_dataset
        self.kind = kind
        self.CATEGORIES = frame_dataset.CATEGORIES
        self._source = {}
        self.tracklets, self.transforms = [], []
        for trk in tracklets:
            key = f'{trk.seq}#{trk.obj_id}'
            if key in self._source:
                raise ValueError(f'tracklet {key} is listed twice')
            transform = draw_transform(kind, tracklet_rng(seed, trk.seq, trk.obj_id), strength, translation_axes)
            self._source[key] = (trk.seq, transform)
            self.transforms.append(transform)
            self.tracklets.append(Tracklet(seq=key, obj_id=trk.obj_id, category=trk.category,
                                           frames=list(trk.frames),
                                           boxes=transform.apply_boxes(np.asarray(trk.boxes).reshape(-1, 7))))

    def _lookup(self, key):
        if key not in self._source:
            raise KeyError(f'PerturbedTracklets has no tracklet key {key!r} (keys look like "<seq>#<obj_id>")')
        return self._source[key]

    @property
    def sequences(self):
        return list(self._source)

    def frame_ids(self, seq):
        return self.base.frame_ids(self._lookup(seq)[0])

    def get_annotations(self, seq):
        source, transform = self._lookup(seq)
        ann = dict(self.base.get_annotations(source))
        ann['boxes'] = transform.apply_boxes(np.asarray(ann['boxes']).reshape(-1, 7))
        return ann

    def get_points(self, seq, frame):
        source, transform = self._lookup(seq)
        points = self.base.get_points(source, frame)
        return points if transform.is_identity else transform.apply_points(points)

    def category_names(self, category):
        return self.base.category_names(category)
