"""Template and search crops.

Template: points inside the (enlarged) reference box, in the box-canonical frame.
Search: points inside the axis-aligned ``POINT_CLOUD_RANGE`` around a centre; x, y are shifted
by the centre, z stays absolute (the range's z bounds are LiDAR heights).
"""
import numba
import numpy as np

from pcdet_sot.utils.box_utils import points_in_box, world_to_box_points


@numba.njit(cache=True)
def _crop_axis_aligned(points, lo, hi, shift):
    """Rows with ``lo <= p[:3] - shift < hi``, returned shifted (columns past 3 copied)."""
    n, c = points.shape
    keep = np.zeros(n, dtype=np.bool_)  # a mask, not an (n, c) buffer: no large allocation per scan
    k = 0
    for i in range(n):
        x = points[i, 0] - shift[0]
        if not (x >= lo[0] and x < hi[0]):
            continue
        y = points[i, 1] - shift[1]
        if not (y >= lo[1] and y < hi[1]):
            continue
        z = points[i, 2] - shift[2]
        if z >= lo[2] and z < hi[2]:
            keep[i] = True
            k += 1
    out = np.empty((k, c), dtype=points.dtype)
    k = 0
    for i in range(n):
        if keep[i]:
            out[k, 0] = points[i, 0] - shift[0]
            out[k, 1] = points[i, 1] - shift[1]
            out[k, 2] = points[i, 2] - shift[2]
            for j in range(3, c):
                out[k, j] = points[i, j]
            k += 1
    return out


def _as_points(points):
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, C>=3), got shape {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float32)


def crop_axis_aligned(points, lo, hi, shift=(0.0, 0.0, 0.0)):
    """Points with ``lo <= xyz - shift < hi`` (per axis), returned with ``xyz - shift``."""
    return _crop_axis_aligned(_as_points(points), np.asarray(lo, dtype=np.float64),
                              np.asarray(hi, dtype=np.float64), np.asarray(shift, dtype=np.float64))


def enlarge_box(box, scale=1.0, offset=0.0):
    """Copy of ``box`` with size ``size * scale + offset`` (offset in metres, whole extent)."""
    box = np.asarray(box, dtype=np.float64).reshape(7).copy()
    box[3:6] = box[3:6] * scale + offset
    if np.any(box[3:6] <= 0):
        raise ValueError(f"enlarged box has a non-positive size {box[3:6]} (scale {scale}, offset {offset})")
    return box


def crop_template(points, box, scale=1.0, offset=0.0):
    """Points inside ``box`` enlarged to ``size * scale + offset``, moved to the canonical frame
    of ``box`` (origin at its centre, x along its heading). ``(N, C)`` -> ``(K, C)`` float32."""
    points = _as_points(points)
    big = enlarge_box(box, scale, offset)
    # cheap axis-aligned pre-cut (the box's circumscribed square) before the exact rotated test
    half_xy = 0.5 * np.hypot(big[3], big[4]) + 1e-3
    half = np.array([half_xy, half_xy, 0.5 * big[5] + 1e-3])
    near = _crop_axis_aligned(points, big[:3] - half, big[:3] + half, np.zeros(3))
    inside = near[points_in_box(near, big)]
    return world_to_box_points(inside, box)


def crop_search(points, center_xyz, point_cloud_range):
    """Points of the search area: ``x, y`` shifted by ``center_xyz[:2]``, ``z`` kept absolute,
    filtered to ``point_cloud_range`` ``[x0, y0, z0, x1, y1, z1]`` (x, y relative to the centre)."""
    pcr = np.asarray(point_cloud_range, dtype=np.float64).reshape(6)
    center = np.asarray(center_xyz, dtype=np.float64).reshape(-1)
    return crop_axis_aligned(points, pcr[:3], pcr[3:], (center[0], center[1], 0.0))


def search_center_of(center_xyz):
    """The world offset of a search frame centred at ``center_xyz``: ``(x, y, 0)``."""
    center = np.asarray(center_xyz, dtype=np.float64).reshape(-1)
    return np.array([center[0], center[1], 0.0])


def boxes_to_search_frame(boxes, search_center):
    """World boxes ``(N, 7)`` -> the search frame (translated by ``-search_center``)."""
    out = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    out[:, :3] -= np.asarray(search_center, dtype=np.float64).reshape(3)
    return out


def boxes_from_search_frame(boxes, search_center):
    """Inverse of :func:`boxes_to_search_frame`."""
    out = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    out[:, :3] += np.asarray(search_center, dtype=np.float64).reshape(3)
    return out
