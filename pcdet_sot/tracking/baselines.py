"""Floor trackers with the online tracker's API (``init(points, box)``, ``track(points)``),
run through the same evaluator as the networks.

* :class:`PreviousBoxTracker` (``previous``): keeps the first box in every frame.
* :class:`ConstantVelocityTracker` (``constant_velocity``): a constant-velocity motion
  model that needs no learning. Only the first box is given (one-pass protocol), so the
  velocity is estimated from the scans: each frame the box is moved by the current
  velocity, then re-centred on the centroid of the points inside a gate around that
  prediction (the box enlarged in x/y, its lowest 10 % cut to drop ground returns),
  corrected by the centroid offset seen in the first frame. With fewer than
  ``min_points`` points in the gate the prediction is kept. The velocity is the smoothed
  displacement between consecutive estimates. Size and heading stay those of the first box.
"""
import numpy as np

from ..utils.box_utils import check_box, points_in_box, rotate_points_z, world_to_box_points
from .motion import ConstantVelocity


class PreviousBoxTracker:
    """The object never moves: every prediction is the initial box."""

    def init(self, points, box):
        self.box = check_box(box).copy()
        self.last_status = 'ok'
        return self.box.copy()

    def track(self, points):
        return self.box.copy()


class ConstantVelocityTracker:
    """Constant-velocity motion model re-centred on the points near the prediction."""

    def __init__(self, gate_scale=1.5, min_points=5, smoothing=0.5):
        self.gate_scale = float(gate_scale)
        self.min_points = int(min_points)
        self.motion = ConstantVelocity(smoothing)

    def _gate(self, box):
        gate = box.copy()
        gate[3:5] *= self.gate_scale
        gate[2] += 0.05 * box[5]
        gate[5] *= 0.9
        return gate

    def _centroid_xy(self, points, box):
        """Mean (x, y) of the points in the gate of ``box`` (None when too few)."""
        inside = points_in_box(points, self._gate(box))
        if inside.sum() < self.min_points:
            return None
        return np.asarray(points, dtype=np.float64)[inside, :2].mean(axis=0)

    def init(self, points, box):
        self.box = check_box(box).copy()
        self.motion.reset()
        centroid = self._centroid_xy(points, self.box)
        # centroid offset in the box frame (visible points sit on the sensor side of the box)
        self.offset = (np.zeros(2) if centroid is None else
                       world_to_box_points(np.r_[centroid, 0.0][None], self.box)[0, :2])
        self.last_status = 'ok'
        return self.box.copy()

    def track(self, points):
        pred = self.motion.predict(self.box)
        centroid = self._centroid_xy(points, pred)
        if centroid is None:
            self.last_status = 'empty_search'
        else:
            self.last_status = 'ok'
            pred[:2] = centroid - rotate_points_z(self.offset[None], pred[6])[0]
        self.motion.update(self.box, pred)
        self.box = pred
        return pred.copy()


_CLASSES = {'previous': PreviousBoxTracker, 'constant_velocity': ConstantVelocityTracker}
BASELINES = tuple(_CLASSES)


def build_baseline(name, **kwargs):
    """A fresh baseline tracker by name (see :data:`BASELINES`)."""
    if name not in _CLASSES:
        raise ValueError(f"unknown baseline tracker '{name}'; valid: {', '.join(BASELINES)}")
    return _CLASSES[name](**kwargs)
