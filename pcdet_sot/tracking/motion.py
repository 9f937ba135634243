"""Motion models of a tracked box between scans, shared by the trackers.

A motion model predicts where the box of the previous scan is in the next one, before the
next scan is looked at, and learns from the box finally chosen:

    guess = motion.predict(prev_box)      # (7,): the search centre / the fallback box
    motion.update(prev_box, box)          # after the frame

* ``none`` (:class:`Stationary`): the prediction is the previous box. This is the protocol
  of the paper and of Open3DSOT: the search area is centred at the previous prediction and a
  frame without a network answer keeps the previous box.
* ``constant_velocity`` (:class:`ConstantVelocity`): the previous box moved by the smoothed
  displacement between consecutive boxes. In the LiDAR frame of a moving ego vehicle even a
  standing pedestrian moves by the ego's speed every scan (0.5 m at 5 m/s and 10 Hz), so the
  guess keeps the object near the search centre and lets the box coast through frames
  where it is occluded.
"""
import numpy as np

class Stationary:
    """The box stays where it was."""

    def reset(self):
        pass

    def predict(self, box):
        return np.array(box, dtype=np.float64)

    def update(self, prev_box, box):
        pass


class ConstantVelocity:
    """xy velocity (metres per scan) as an exponential average of the box displacements.

    Args:
        smoothing: weight of the old velocity in each update (0: the last step only).
    """

    def __init__(self, smoothing=0.5):
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f'smoothing must be in [0, 1), got {smoothing}')
        self.smoothing = float(smoothing)
        self.reset()

    def reset(self):
        self.velocity = np.zeros(2)

    def predict(self, box):
        out = np.array(box, dtype=np.float64)
        out[:2] += self.velocity
        return out

    def update(self, prev_box, box):
        step = np.asarray(box, dtype=np.float64)[:2] - np.asarray(prev_box, dtype=np.float64)[:2]
        self.velocity = self.smoothing * self.velocity + (1.0 - self.smoothing) * step


_CLASSES = {'none': Stationary, 'constant_velocity': ConstantVelocity}
MOTION_MODELS = tuple(_CLASSES)


def build_motion_model(name, **kwargs):
    """A fresh motion model by name (see :data:`MOTION_MODELS`)."""
    if name not in _CLASSES:
        raise ValueError(f"unknown motion model '{name}'; valid: {', '.join(MOTION_MODELS)}")
    return _CLASSES[name](**kwargs)
