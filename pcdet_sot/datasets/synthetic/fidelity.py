"""Sim-vs-real measures of a replayed frame against its real scan (tools/bench/replay_fidelity.py).

Both scans are measured the same way: points inside each labelled box, points per range ring,
and the ground height under each box (the median height of the low points in a ring around
the box's footprint).
"""
import numpy as np

from ...utils.box_utils import points_in_boxes_mask

RANGE_RINGS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))
GROUND_RING = (0.5, 2.5)      # metres beyond the box's footprint radius
GROUND_BAND = 0.5             # points up to this far above the box bottom count as ground
POINT_RATIO_GOAL = (0.5, 2.0)


def box_point_counts(points, boxes):
    """``(K,)`` points inside each box ``(K, 7)``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return points_in_boxes_mask(np.asarray(points)[:, :3], boxes).sum(axis=0).astype(np.int64)


def ring_counts(points, rings=RANGE_RINGS):
    """``(R,)`` points whose horizontal range falls in each ``[lo, hi)`` ring."""
    r = np.hypot(points[:, 0], points[:, 1])
    return np.array([int(((r >= lo) & (r < hi)).sum()) for lo, hi in rings], dtype=np.int64)


def ground_heights(points, boxes):
    """``(K,)`` ground height under each box: the median ``z`` of the points in a ring around
    its footprint that lie below ``bottom + GROUND_BAND`` (NaN where that ring is empty)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = np.full(boxes.shape[0], np.nan)
    for i, b in enumerate(boxes):
        radius = np.hypot(b[3], b[4]) / 2
        d = np.hypot(points[:, 0] - b[0], points[:, 1] - b[1])
        low = points[:, 2] < b[2] - b[5] / 2 + GROUND_BAND
        ring = (d >= radius + GROUND_RING[0]) & (d < radius + GROUND_RING[1]) & low
        if ring.any():
            out[i] = float(np.median(points[ring, 2]))
    return out


def compare_frame(real_points, replay_points, boxes, names, track_ids):
    """Per-box and per-ring comparison of one frame.

    Returns:
        ``{'boxes': [{'track_id', 'name', 'range', 'real', 'replay', 'ratio', 'bottom',
        'ground_real', 'ground_replay'}], 'rings': [{'ring', 'real', 'replay', 'ratio'}],
        'points': (real total, replay total)}``; ``ratio`` is replay / real (inf where real is 0).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    real_n, rep_n = box_point_counts(real_points, boxes), box_point_counts(replay_points, boxes)
    g_real, g_rep = ground_heights(real_points, boxes), ground_heights(replay_points, boxes)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(real_n > 0, rep_n / np.maximum(real_n, 1), np.where(rep_n > 0, np.inf, np.nan))
    rows = [dict(track_id=int(track_ids[i]), name=str(names[i]), range=float(np.hypot(*boxes[i, :2])),
                 real=int(real_n[i]), replay=int(rep_n[i]), ratio=float(ratio[i]),
                 bottom=float(boxes[i, 2] - boxes[i, 5] / 2), ground_real=float(g_real[i]),
                 ground_replay=float(g_rep[i]))
            for i in range(boxes.shape[0])]
    rr, rp = ring_counts(real_points), ring_counts(replay_points)
    rings = [dict(ring=f'{lo:g}-{hi:g} m', real=int(a), replay=int(b), ratio=float(b / a) if a else float('nan'))
             for (lo, hi), a, b in zip(RANGE_RINGS, rr, rp)]
    return {'boxes': rows, 'rings': rings, 'points': (int(real_points.shape[0]), int(replay_points.shape[0]))}


def within_goal(row, goal=POINT_RATIO_GOAL):
    """Whether a box row's replay count is within ``goal`` times its real count (a box with no
    real point meets it only with no replayed point either)."""
    if row['real'] == 0:
        return row['replay'] == 0
    return goal[0] <= row['ratio'] <= goal[1]
