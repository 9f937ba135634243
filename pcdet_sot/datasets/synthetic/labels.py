"""KITTI tracking label lines for the boxes of one frame.

Columns: ``frame track_id type truncated occluded alpha left top right bottom h w l x y z
ry``, the 3D box in the rectified camera frame with its origin at the bottom centre.

``truncated`` (0, 1, 2) says how much of the box's image projection falls outside the
1242 x 375 colour image: 0 inside, 1 partly outside, 2 mostly outside or not in the image at
all (behind or beside the camera; such objects are labelled anyway, with the 2D box written
as ``-1 -1 -1 -1``). ``occluded`` comes from the ray casting: the fraction of the rays that
would hit the object were nothing in front of it that really do hit it: 0 for >= 80 %, 1 for
>= 40 %, 2 below (also fully hidden), 3 when no ray reaches it at all (too far, or between
the beams).
"""
import numpy as np

from ...utils.box_utils import boxes_lidar_to_camera, boxes_to_corners_3d, limit_period
from .calib import IMAGE_SIZE


def occlusion_levels(potential, visible):
    """``(K,)`` KITTI occlusion levels from per-object ray counts."""
    potential = np.asarray(potential, dtype=np.float64)
    frac = np.divide(np.asarray(visible, dtype=np.float64), potential,
                     out=np.zeros_like(potential), where=potential > 0)
    levels = np.where(frac >= 0.8, 0, np.where(frac >= 0.4, 1, 2))
    return np.where(potential > 0, levels, 3)


def image_boxes(boxes_lidar, calib):
    """2D boxes ``(K, 4)`` clipped to the image and truncation levels ``(K,)``."""
    w, h = IMAGE_SIZE
    k = boxes_lidar.shape[0]
    corners = boxes_to_corners_3d(boxes_lidar).reshape(-1, 3)
    uv, depth = calib.rect_to_image(calib.lidar_to_rect(corners))
    uv, depth = uv.reshape(k, 8, 2), depth.reshape(k, 8)
    bbox = np.full((k, 4), -1.0)
    trunc = np.full(k, 2, np.int64)
    for i in range(k):
        front = depth[i] > 0.1
        if not front.any():
            continue
        lo, hi = uv[i, front].min(0), uv[i, front].max(0)
        clipped = np.array([max(lo[0], 0), max(lo[1], 0), min(hi[0], w - 1), min(hi[1], h - 1)])
        if clipped[2] <= clipped[0] or clipped[3] <= clipped[1]:
            continue
        area = (hi[0] - lo[0]) * (hi[1] - lo[1])
        inside = (clipped[2] - clipped[0]) * (clipped[3] - clipped[1]) / max(area, 1e-9)
        inside *= front.mean()  # corners behind the camera count as outside
        bbox[i] = clipped
        trunc[i] = 0 if inside > 0.98 else (1 if inside > 0.5 else 2)
    return bbox, trunc


def label_lines(frame, boxes_lidar, names, track_ids, potential, visible, calib):
    """One KITTI tracking label line per box, sorted as given."""
    boxes_lidar = np.asarray(boxes_lidar, dtype=np.float64).reshape(-1, 7)
    if boxes_lidar.shape[0] == 0:
        return []
    cam = boxes_lidar_to_camera(boxes_lidar, calib.r_rect, calib.tr_velo_to_cam)
    alpha = limit_period(cam[:, 6] - np.arctan2(cam[:, 0], cam[:, 2]))
    bbox, trunc = image_boxes(boxes_lidar, calib)
    occ = occlusion_levels(potential, visible)
    lines = []
    for i in range(boxes_lidar.shape[0]):
        vals = ' '.join(f'{v:.6f}' for v in (alpha[i], *bbox[i], *cam[i, 3:6], *cam[i, 0:3], cam[i, 6]))
        lines.append(f'{frame} {int(track_ids[i])} {names[i]} {trunc[i]} {occ[i]} {vals}')
    return lines
