"""LiDAR boxes ``[x, y, z, dx, dy, dz, heading]`` (OpenPCDet convention).

Centre, size along the box's own x/y/z, yaw about +z. The box-canonical frame has its origin
at the box centre and its x axis along the heading.
"""
import numba
import numpy as np

_CORNER_SIGNS = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                          [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], dtype=np.float64) / 2


def _as_boxes(boxes):
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.shape[-1] != 7:
        raise ValueError(f"boxes must have 7 values [x, y, z, dx, dy, dz, heading], got shape {boxes.shape}")
    return boxes


def check_box(box):
    """One box as 7 finite float64 values ``[x, y, z, dx, dy, dz, heading]``; anything else
    raises a ValueError showing what was given (what a tracker's ``init`` accepts)."""
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    if box.shape != (7,) or not np.all(np.isfinite(box)) or np.any(box[3:6] <= 0):
        raise ValueError(f"box must be 7 finite values [x, y, z, dx, dy, dz, heading] with positive sizes, got {box}")
    return box


def rotate_points_z(points_xy, angle):
    """Rotate ``(N, >=2)`` points about +z by ``angle`` (scalar); other columns kept."""
    cos, sin = np.cos(angle), np.sin(angle)
    out = np.array(points_xy, copy=True)
    x, y = points_xy[:, 0], points_xy[:, 1]
    out[:, 0] = x * cos - y * sin
    out[:, 1] = x * sin + y * cos
    return out


def boxes_to_corners_3d(boxes):
    """``(N, 7)`` boxes -> ``(N, 8, 3)`` corners; 0-3 bottom, 4-7 top, 0/4 at +x +y."""
    boxes = _as_boxes(boxes).reshape(-1, 7)
    local = boxes[:, None, 3:6] * _CORNER_SIGNS[None]
    cos, sin = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = local[..., 0] * cos - local[..., 1] * sin
    y = local[..., 0] * sin + local[..., 1] * cos
    return np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, 0:3]


@numba.njit(cache=True)
def _points_in_boxes(points, boxes, out):
    for j in range(boxes.shape[0]):
        cx, cy, cz = boxes[j, 0], boxes[j, 1], boxes[j, 2]
        hx, hy, hz = boxes[j, 3] / 2, boxes[j, 4] / 2, boxes[j, 5] / 2
        cos, sin = np.cos(-boxes[j, 6]), np.sin(-boxes[j, 6])
        for i in range(points.shape[0]):
            dz = points[i, 2] - cz
            if dz > hz or dz < -hz:
                continue
            dx = points[i, 0] - cx
            dy = points[i, 1] - cy
            lx = dx * cos - dy * sin
            if lx > hx or lx < -hx:
                continue
            ly = dx * sin + dy * cos
            if -hy <= ly <= hy:
                out[i, j] = True


def points_in_boxes_mask(points, boxes):
    """``(N, >=3)`` points, ``(M, 7)`` boxes -> ``(N, M)`` bool, borders inclusive."""
    boxes = _as_boxes(boxes).reshape(-1, 7)
    pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)
    out = np.zeros((pts.shape[0], boxes.shape[0]), dtype=np.bool_)
    _points_in_boxes(pts, np.ascontiguousarray(boxes), out)
    return out


def points_in_box(points, box, scale=1.0):
    """``(N,)`` bool mask of points inside one box, its size multiplied by ``scale``."""
    box = _as_boxes(box).reshape(7).copy()
    box[3:6] *= scale
    return points_in_boxes_mask(points, box[None])[:, 0]


def world_to_box_points(points, box):
    """Points ``(N, C)`` -> the box-canonical frame (xyz moved, extra columns kept)."""
    box = _as_boxes(box).reshape(7)
    out = np.array(points, dtype=np.result_type(np.asarray(points).dtype, np.float32))
    out[:, :3] -= box[:3].astype(out.dtype)
    return rotate_points_z(out, -box[6])


def box_to_world_points(points, box):
    """Inverse of :func:`world_to_box_points`."""
    box = _as_boxes(box).reshape(7)
    out = rotate_points_z(np.asarray(points), box[6])
    out[:, :3] += box[:3].astype(out.dtype)
    return out


def limit_period(angle, offset=0.5, period=2 * np.pi):
    """Wrap ``angle`` into ``[-offset * period, (1 - offset) * period)``."""
    return angle - np.floor(angle / period + offset) * period


def world_to_box_boxes(boxes, ref_box):
    """Boxes ``(N, 7)`` expressed in the canonical frame of ``ref_box``."""
    boxes = _as_boxes(boxes).reshape(-1, 7)
    ref = _as_boxes(ref_box).reshape(7)
    out = boxes.copy()
    out[:, :3] = world_to_box_points(boxes[:, :3], ref)
    out[:, 6] = limit_period(boxes[:, 6] - ref[6])
    return out


def box_to_world_boxes(boxes, ref_box):
    """Inverse of :func:`world_to_box_boxes`."""
    boxes = _as_boxes(boxes).reshape(-1, 7)
    ref = _as_boxes(ref_box).reshape(7)
    out = boxes.copy()
    out[:, :3] = box_to_world_points(boxes[:, :3], ref)
    out[:, 6] = limit_period(boxes[:, 6] + ref[6])
    return out


def offset_box(box, offset):
    """Move ``box`` by ``(dx, dy, dz, dheading)`` given in the box's own frame."""
    box = _as_boxes(box).reshape(7).copy()
    offset = np.asarray(offset, dtype=np.float64).reshape(-1)
    if offset.shape[0] not in (3, 4):
        raise ValueError(f"offset must be (dx, dy, dz) or (dx, dy, dz, dheading), got {offset}")
    box[:3] = box_to_world_points(offset[None, :3], box)[0]
    if offset.shape[0] == 4:
        box[6] = limit_period(box[6] + offset[3])
    return box


def boxes_camera_to_lidar(boxes_cam, r_rect, tr_velo_to_cam):
    """KITTI camera boxes ``(N, 7)`` as ``[x, y, z, h, w, l, ry]`` (rectified camera frame, bottom
    centre) -> LiDAR boxes ``[x, y, z, dx=l, dy=w, dz=h, heading]``.

    ``r_rect`` is 3x3, ``tr_velo_to_cam`` is 3x4 (velodyne -> reference camera).
    """
    boxes_cam = np.asarray(boxes_cam, dtype=np.float64).reshape(-1, 7)
    xyz_rect, h, w, l, ry = boxes_cam[:, 0:3], boxes_cam[:, 3], boxes_cam[:, 4], boxes_cam[:, 5], boxes_cam[:, 6]
    xyz_ref = xyz_rect @ np.linalg.inv(r_rect).T
    rot, trans = tr_velo_to_cam[:, :3], tr_velo_to_cam[:, 3]
    xyz_lidar = (xyz_ref - trans) @ rot  # rot is orthonormal: inverse is its transpose
    xyz_lidar[:, 2] += h / 2
    heading = limit_period(-(np.pi / 2 + ry))
    return np.concatenate([xyz_lidar, l[:, None], w[:, None], h[:, None], heading[:, None]], axis=1)


def boxes_lidar_to_camera(boxes_lidar, r_rect, tr_velo_to_cam):
    """Inverse of :func:`boxes_camera_to_lidar`; returns ``[x, y, z, h, w, l, ry]``."""
    boxes = _as_boxes(boxes_lidar).reshape(-1, 7)
    bottom = boxes[:, 0:3].copy()
    bottom[:, 2] -= boxes[:, 5] / 2
    xyz_ref = bottom @ tr_velo_to_cam[:, :3].T + tr_velo_to_cam[:, 3]
    xyz_rect = xyz_ref @ np.asarray(r_rect).T
    ry = limit_period(-boxes[:, 6] - np.pi / 2)
    return np.concatenate([xyz_rect, boxes[:, 5:6], boxes[:, 4:5], boxes[:, 3:4], ry[:, None]], axis=1)
