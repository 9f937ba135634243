"""Training augmentation of the search area (never the template), in the search frame.

``DATA_AUGMENTOR.AUG_CONFIG_LIST`` entries (applied in order):

- ``random_flip_y`` (``PROBABILITY``): y -> -y, heading -> -heading;
- ``random_rotation`` (``ROT_RANGE`` [lo, hi] rad): rotation about the search centre (z axis);
- ``random_scaling`` (``SCALE_RANGE`` [lo, hi]): xyz and box size times s.

``DATA_AUGMENTOR.DISABLE_AUG_LIST`` names entries to skip.
"""
import numpy as np
from easydict import EasyDict

from pcdet_sot.config_schema import Module
from pcdet_sot.utils.box_utils import limit_period, rotate_points_z


def _flip_y(cfg, points, box, rng):
    if rng.random() < cfg.get('PROBABILITY', 0.5):
        points[:, 1] = -points[:, 1]
        box[1] = -box[1]
        box[6] = -box[6]
    return points, box


def _rotation(cfg, points, box, rng):
    angle = rng.uniform(*cfg.ROT_RANGE)
    points = rotate_points_z(points, angle)
    box[:2] = rotate_points_z(box[None, :2], angle)[0]
    box[6] = limit_period(box[6] + angle)
    return points, box


def _scaling(cfg, points, box, rng):
    scale = rng.uniform(*cfg.SCALE_RANGE)
    points[:, :3] *= scale
    box[:6] *= scale
    return points, box


AUGMENTATIONS = {'random_flip_y': _flip_y, 'random_rotation': _rotation, 'random_scaling': _scaling}
AUGMENTATION_KEYS = {'random_flip_y': {'PROBABILITY': float}, 'random_rotation': {'ROT_RANGE': [float]},
                     'random_scaling': {'SCALE_RANGE': [float]}}
AUGMENTOR_KEYS = {'DISABLE_AUG_LIST': [str],  # DATA_CONFIG.DATA_AUGMENTOR (pcdet_sot.config_schema)
                  'AUG_CONFIG_LIST': [Module('DATA_AUGMENTOR', table=AUGMENTATION_KEYS)]}


class SearchAugmentor:
    """``__call__(points (N, C), gt_box (7,), rng)`` -> augmented copies, both in the search frame."""

    def __init__(self, augmentor_cfg):
        augmentor_cfg = EasyDict(augmentor_cfg or {})
        disabled = set(augmentor_cfg.get('DISABLE_AUG_LIST', []))
        self.ops = []
        for cfg in augmentor_cfg.get('AUG_CONFIG_LIST', []):
            if cfg.NAME not in AUGMENTATIONS:
                raise KeyError(f"unknown DATA_AUGMENTOR NAME '{cfg.NAME}'; valid names: "
                               f"{', '.join(AUGMENTATIONS)}")
            if cfg.NAME not in disabled:
                self.ops.append((cfg, AUGMENTATIONS[cfg.NAME]))

    def crop_margin(self):
        """Factor by which to enlarge the (square, centred) xy pre-crop before augmenting so
        that the final range is still fully covered after rotation and shrinking."""
        factor = 1.0
        for cfg, op in self.ops:
            if op is _rotation:  # a square turned by a needs (cos a + sin a) of its half-size
                angle = min(max(abs(a) for a in cfg.ROT_RANGE), np.pi / 4)
                factor *= np.cos(angle) + np.sin(angle)
            elif op is _scaling:
                factor /= min(cfg.SCALE_RANGE)
        return factor

    def __call__(self, points, gt_box, rng):
        points = np.array(points, dtype=np.float32, copy=True)
        box = np.array(gt_box, dtype=np.float64, copy=True).reshape(7)
        for cfg, op in self.ops:
            points, box = op(cfg, points, box, rng)
        return points, box
