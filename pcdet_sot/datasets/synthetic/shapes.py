"""Object shapes: each class as a union of primitives inside its labelled box, and its sizes.

A template ``(P, 11)`` lists primitives in the object frame (origin at the box's bottom
centre, x forward): ``[kind, x, y, yaw, a, b, zlo, zhi, reflectivity, swing, swing_phase]``.
Limbs and pedals swing along x by ``swing * sin(gait_phase + swing_phase)``; every primitive
stays inside the ``l x w x h`` box it is built for whatever the phase.
"""
import numpy as np

from .sensor import PRIM_BOX, PRIM_CYLINDER

CLASSES = ('Car', 'Van', 'Pedestrian', 'Cyclist')
# what a KITTI label type is drawn as (the KITTI replay): trucks and trams as tall vans, sitting
# persons as pedestrians, Misc as a plain box
KITTI_SHAPES = {'Car': 'Car', 'Van': 'Van', 'Truck': 'Van', 'Tram': 'Van', 'Pedestrian': 'Pedestrian',
                'Person': 'Pedestrian', 'Person_sitting': 'Pedestrian', 'Cyclist': 'Cyclist', 'Misc': 'Misc'}
# the smallest (l, w, h) each shape can be built in; a smaller label box gets the shape of this size
SHAPE_MIN_SIZE = {'Car': (1.0, 0.6, 0.6), 'Van': (1.0, 0.6, 0.6), 'Pedestrian': (0.3, 0.3, 0.6),
                  'Cyclist': (0.8, 0.3, 0.8), 'Misc': (0.1, 0.1, 0.1)}
BOX_MARGIN = 0.05  # metres between the shape and its label box
# label-box size (l, w, h): mean and spread, from the KITTI tracking labels' statistics
SIZE_MEAN = {'Car': (3.9, 1.6, 1.5), 'Van': (5.0, 1.9, 2.2),
             'Pedestrian': (0.8, 0.6, 1.75), 'Cyclist': (1.8, 0.6, 1.7)}
SIZE_STD = {'Car': (0.35, 0.1, 0.12), 'Van': (0.6, 0.15, 0.25),
            'Pedestrian': (0.12, 0.08, 0.09), 'Cyclist': (0.12, 0.08, 0.08)}
SIZE_MIN = {'Car': (3.0, 1.4, 1.3), 'Van': (3.9, 1.6, 1.75),
            'Pedestrian': (0.55, 0.45, 1.45), 'Cyclist': (1.55, 0.45, 1.5)}


def sample_size(cls, rng):
    """``(l, w, h)`` from a normal clipped to +-2.5 std and the class minimum."""
    mean, std = np.array(SIZE_MEAN[cls]), np.array(SIZE_STD[cls])
    size = mean + std * np.clip(rng.standard_normal(3), -2.5, 2.5)
    return np.maximum(size, SIZE_MIN[cls])


def _row(kind, x, y, a, b, zlo, zhi, refl, swing=0.0, phase=0.0, yaw=0.0):
    return [kind, x, y, yaw, a, b, zlo, zhi, refl, swing, phase]


def _wheels(l, w, top, wheel_x):
    return [_row(PRIM_BOX, sx * wheel_x, sy * (w / 2 - 0.12), 0.3, 0.11, 0.0, top, 0.05)
            for sx in (-1, 1) for sy in (-1, 1)]


def car_template(l, w, h, paint):
    """Body + cabin (narrower, shorter, set back) + four wheels under the body."""
    clear = 0.12 * h
    belt = 0.56 * h
    return [_row(PRIM_BOX, 0.0, 0.0, l / 2, w / 2, clear, belt, paint),
            _row(PRIM_BOX, -0.06 * l, 0.0, 0.27 * l, 0.44 * w, belt, h, 0.12),
            *_wheels(l, w, clear, 0.32 * l)]


def van_template(l, w, h, paint):
    """Tall box body, a low bonnet in front with a windscreen step, wheels under both."""
    clear = 0.1 * h
    split = 0.3 * l  # body from the back to here, bonnet from here to the front
    return [_row(PRIM_BOX, (split - l / 2) / 2, 0.0, (split + l / 2) / 2, w / 2, clear, h, paint),
            _row(PRIM_BOX, (split + l / 2) / 2, 0.0, (l / 2 - split) / 2, w / 2, clear, 0.5 * h, paint),
            _row(PRIM_BOX, split + 0.03 * l, 0.0, 0.03 * l, 0.47 * w, 0.5 * h, 0.8 * h, 0.1),
            *_wheels(l, w, clear, 0.35 * l)]


def pedestrian_template(l, w, h, cloth, skin=0.35):
    """Legs, torso, neck, head and arms; legs and arms swing with the gait."""
    leg_r, arm_r = 0.075, 0.045
    hip, shoulder = 0.47 * h, 0.8 * h
    torso_y = min(0.19, w / 2 - 2 * arm_r - 0.02)
    leg_swing = max(l / 2 - leg_r - 0.01, 0.0)
    arm_swing = max(min(0.15, l / 2 - arm_r - 0.01), 0.0)
    rows = [_row(PRIM_CYLINDER, 0.0, sy * 0.1, leg_r, 0.0, 0.0, hip, cloth, leg_swing, ph)
            for sy, ph in ((1, 0.0), (-1, np.pi))]
    rows += [_row(PRIM_BOX, 0.0, 0.0, 0.12, torso_y, hip, shoulder, cloth),
             _row(PRIM_CYLINDER, 0.0, 0.0, 0.05, 0.0, shoulder, 0.86 * h, skin),
             _row(PRIM_CYLINDER, 0.0, 0.0, 0.1, 0.0, 0.86 * h, h, skin)]
    rows += [_row(PRIM_CYLINDER, 0.0, sy * (torso_y + arm_r + 0.005), arm_r, 0.0, 0.46 * h,
                  shoulder, cloth, arm_swing, ph)
             for sy, ph in ((1, np.pi), (-1, 0.0))]
    return rows


def cyclist_template(l, w, h, cloth, frame_refl):
    """Two thin wheels, frame, handlebar, and a rider (pedalling legs, torso, arms, head)."""
    wheel_r = min(0.34, l / 4)
    wx = l / 2 - wheel_r
    seat = 0.55 * h
    rows = [_row(PRIM_BOX, sx * wx, 0.0, wheel_r, 0.025, 0.0, 2 * wheel_r, 0.15) for sx in (-1, 1)]
    rows += [_row(PRIM_BOX, 0.0, 0.0, 0.75 * wx, 0.03, 0.5 * wheel_r, 2 * wheel_r + 0.05, frame_refl),
             _row(PRIM_BOX, 0.8 * wx, 0.0, 0.03, min(0.28, w / 2 - 0.02), seat + 0.1, seat + 0.14,
                  frame_refl)]
    rows += [_row(PRIM_CYLINDER, -0.1 * wx, sy * 0.12, 0.07, 0.0, 0.25 * h, seat, cloth, 0.12, ph)
             for sy, ph in ((1, 0.0), (-1, np.pi))]
    rows += [_row(PRIM_BOX, 0.0, 0.0, 0.16, min(0.18, w / 2 - 0.09), seat, 0.84 * h, cloth),
             _row(PRIM_CYLINDER, 0.2 * wx, 0.0, 0.1, 0.0, 0.86 * h, h, 0.35)]
    rows += [_row(PRIM_CYLINDER, 0.5 * wx, sy * min(0.2, w / 2 - 0.05), 0.04, 0.0, seat + 0.12,
                  0.8 * h, cloth) for sy in (1, -1)]
    return rows


def object_template(cls, size, rng):
    """``(P, 11)`` template for one object of ``cls`` with label size ``(l, w, h)``; the
    shape keeps ``BOX_MARGIN`` from the box's sides and top, so range noise keeps the
    object's returns inside its label box as annotators draw it."""
    l, w, h = (float(v) - 2 * BOX_MARGIN for v in size)
    h += BOX_MARGIN
    if cls == 'Car':
        rows = car_template(l, w, h, rng.uniform(0.15, 0.6))
    elif cls == 'Van':
        rows = van_template(l, w, h, rng.uniform(0.2, 0.6))
    elif cls == 'Pedestrian':
        rows = pedestrian_template(l, w, h, rng.uniform(0.15, 0.55))
    elif cls == 'Cyclist':
        rows = cyclist_template(l, w, h, rng.uniform(0.15, 0.55), rng.uniform(0.3, 0.7))
    elif cls == 'Misc':
        rows = [_row(PRIM_BOX, 0.0, 0.0, l / 2, w / 2, 0.0, h, rng.uniform(0.15, 0.6))]
    else:
        raise ValueError(f'unknown object class {cls!r}; valid: {", ".join(CLASSES + ("Misc",))}')
    return np.array(rows, dtype=np.float64)


def place_templates(tpl, obj_idx, poses, gait):
    """World primitives of many objects.

    Args:
        tpl (P, 11): templates of all objects, stacked; obj_idx (P,): the object of each row.
        poses (K, 4): ``[x, y, z_bottom, yaw]`` per object. gait (K, 2): ``[phase, scale]``
            (scale 0 for a standing pedestrian, 1 in full stride).
    Returns:
        prims (P, 9), rows in the order of ``tpl``.
    """
    poses = np.asarray(poses, dtype=np.float64)[obj_idx]
    gait = np.asarray(gait, dtype=np.float64)[obj_idx]
    lx = tpl[:, 1] + tpl[:, 9] * gait[:, 1] * np.sin(gait[:, 0] + tpl[:, 10])
    cos, sin = np.cos(poses[:, 3]), np.sin(poses[:, 3])
    prims = tpl[:, :9].copy()
    prims[:, 1] = poses[:, 0] + lx * cos - tpl[:, 2] * sin
    prims[:, 2] = poses[:, 1] + lx * sin + tpl[:, 2] * cos
    prims[:, 3] = tpl[:, 3] + poses[:, 3]
    prims[:, 6:8] += poses[:, 2:3]
    return prims
