"""Exact 3D IoU of LiDAR boxes ``[x, y, z, dx, dy, dz, heading]`` on the CPU (numba).

IoU = (BEV intersection area * vertical overlap) / union volume. The BEV intersection is
computed exactly (up to float64 rounding): box ``b`` is expressed in the canonical frame of
box ``a``, where ``a`` is the axis-aligned rectangle ``[-dx/2, dx/2] x [-dy/2, dy/2]``, and
``b``'s quadrilateral is clipped against the four sides of that rectangle
(Sutherland-Hodgman; both shapes are convex, so the result is their exact intersection).

Boxes that only touch (share an edge or a face) have IoU 0. Rounding of the rotated corners
can leave a sliver of area ~1e-16 between them, so an intersection area (or a vertical
overlap) below ``1e-12`` of the smaller box's area (or height) is treated as zero.
Zero-size boxes give IoU 0, never NaN.
"""
import numba
import numpy as np

# Relative size under which an overlap is rounding noise of touching boxes (see module doc).
_TOUCH_RTOL = 1e-12
# Pairs per work chunk of the parallel kernels (each chunk owns its clipping buffers).
_CHUNK = 1024


@numba.njit(cache=True, inline='always')
def _clip(u_in, v_in, n, u_out, v_out, sign, bound):
    """Clip the polygon ``(u_in, v_in)[:n]`` to the half-plane ``sign * u <= bound``.

    ``u`` is the coordinate the half-plane tests (x or y, passed swapped by the caller);
    returns the vertex count written to ``(u_out, v_out)``.
    """
    m = 0
    pu, pv = u_in[n - 1], v_in[n - 1]
    p_in = sign * pu <= bound
    for i in range(n):
        qu, qv = u_in[i], v_in[i]
        q_in = sign * qu <= bound
        if q_in != p_in:
            # One endpoint strictly outside: the denominator is non-zero.
            t = (bound - sign * pu) / (sign * qu - sign * pu)
            u_out[m] = sign * bound
            v_out[m] = pv + t * (qv - pv)
            m += 1
        if q_in:
            u_out[m] = qu
            v_out[m] = qv
            m += 1
        pu, pv, p_in = qu, qv, q_in
    return m


@numba.njit(cache=True, inline='always')
def _polygon_area(xs, ys, n):
    """Shoelace area of a convex polygon, taken relative to its first vertex (keeps a
    degenerate polygon whose vertices lie on one line exactly at 0)."""
    area = 0.0
    x0, y0 = xs[0], ys[0]
    for i in range(1, n - 1):
        area += (xs[i] - x0) * (ys[i + 1] - y0) - (xs[i + 1] - x0) * (ys[i] - y0)
    return 0.5 * abs(area)


@numba.njit(cache=True, inline='always')
def _bev_intersection(a, b, xs, ys, xt, yt):
    """Intersection area of the BEV rectangles of boxes ``a`` and ``b`` (rows of 7)."""
    hax, hay = 0.5 * a[3], 0.5 * a[4]
    hbx, hby = 0.5 * b[3], 0.5 * b[4]
    dx, dy = b[0] - a[0], b[1] - a[1]
    # Circumscribed circles apart: no overlap.
    reach = np.sqrt(hax * hax + hay * hay) + np.sqrt(hbx * hbx + hby * hby)
    if dx * dx + dy * dy >= reach * reach:
        return 0.0
    ca, sa = np.cos(a[6]), np.sin(a[6])
    cx = ca * dx + sa * dy  # b's centre in a's frame
    cy = -sa * dx + ca * dy
    rel = b[6] - a[6]
    cr, sr = np.cos(rel), np.sin(rel)
    # b's corners in a's frame, counter-clockwise.
    ex_x, ex_y = cr * hbx, sr * hbx  # half extent along b's x axis
    ey_x, ey_y = -sr * hby, cr * hby  # half extent along b's y axis
    xs[0], ys[0] = cx + ex_x + ey_x, cy + ex_y + ey_y
    xs[1], ys[1] = cx - ex_x + ey_x, cy - ex_y + ey_y
    xs[2], ys[2] = cx - ex_x - ey_x, cy - ex_y - ey_y
    xs[3], ys[3] = cx + ex_x - ey_x, cy + ex_y - ey_y
    n = _clip(xs, ys, 4, xt, yt, 1.0, hax)
    if n < 3:
        return 0.0
    n = _clip(xt, yt, n, xs, ys, -1.0, hax)
    if n < 3:
        return 0.0
    n = _clip(ys, xs, n, yt, xt, 1.0, hay)  # y tests: coordinates swapped
    if n < 3:
        return 0.0
    n = _clip(yt, xt, n, ys, xs, -1.0, hay)
    if n < 3:
        return 0.0
    area = _polygon_area(xs, ys, n)
    if area <= _TOUCH_RTOL * min(a[3] * a[4], b[3] * b[4]):
        return 0.0
    return area


@numba.njit(cache=True, inline='always')
def _pair_iou(a, b, use_height, xs, ys, xt, yt):
    if use_height:
        # Relative to a's centre, so identical boxes overlap by exactly dz.
        ha, hb, dz = 0.5 * a[5], 0.5 * b[5], b[2] - a[2]
        overlap_h = min(ha, dz + hb) - max(-ha, dz - hb)
        if overlap_h <= _TOUCH_RTOL * min(a[5], b[5]):
            return 0.0
    else:
        overlap_h = 1.0
    inter_area = _bev_intersection(a, b, xs, ys, xt, yt)
    if inter_area == 0.0:
        return 0.0
    inter = inter_area * overlap_h
    if use_height:
        union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter
    else:
        union = a[3] * a[4] + b[3] * b[4] - inter
    # inter > 0 implies both boxes have positive size, hence union >= max volume > 0.
    return min(inter / union, 1.0)


@numba.njit(cache=True, parallel=True)
def _iou_pairs(boxes_a, boxes_b, use_height, out):
    n = boxes_a.shape[0]
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    for c in numba.prange(n_chunks):
        # At most 8 vertices: a quadrilateral clipped by 4 lines gains one vertex per line.
        xs, ys = np.empty(8), np.empty(8)
        xt, yt = np.empty(8), np.empty(8)
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            out[i] = _pair_iou(boxes_a[i], boxes_b[i], use_height, xs, ys, xt, yt)


@numba.njit(cache=True, parallel=True)
def _iou_matrix(boxes_a, boxes_b, use_height, out):
    for i in numba.prange(boxes_a.shape[0]):
        xs, ys = np.empty(8), np.empty(8)
        xt, yt = np.empty(8), np.empty(8)
        for j in range(boxes_b.shape[0]):
            out[i, j] = _pair_iou(boxes_a[i], boxes_b[j], use_height, xs, ys, xt, yt)


def _check_boxes(boxes, name):
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(f"{name} must have shape (N, 7) [x, y, z, dx, dy, dz, heading], "
                         f"got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} holds a non-finite value at row {bad[0]}, column {bad[1]}: "
                         f"{arr[bad[0]].tolist()}")
    if (arr[:, 3:6] < 0).any():
        row = int(np.argwhere((arr[:, 3:6] < 0).any(axis=1))[0, 0])
        raise ValueError(f"{name} has a negative size at row {row}: {arr[row].tolist()}")
    return np.ascontiguousarray(arr)


def _aligned(boxes_a, boxes_b, use_height):
    a = _check_boxes(boxes_a, 'boxes_a')
    b = _check_boxes(boxes_b, 'boxes_b')
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"boxes_a and boxes_b must pair up row by row, got {a.shape[0]} "
                         f"and {b.shape[0]} boxes")
    out = np.empty(a.shape[0], dtype=np.float64)
    _iou_pairs(a, b, use_height, out)
    return out


def boxes_iou3d(boxes_a, boxes_b):
    """3D IoU of aligned pairs: ``(N, 7)``, ``(N, 7)`` -> ``(N,)`` float64 in [0, 1]."""
    return _aligned(boxes_a, boxes_b, True)


def boxes_iou_bev(boxes_a, boxes_b):
    """Bird's-eye-view IoU (rotated rectangles, z ignored) of aligned pairs -> ``(N,)``."""
    return _aligned(boxes_a, boxes_b, False)


def boxes_iou3d_matrix(boxes_a, boxes_b):
    """3D IoU of every pair: ``(N, 7)``, ``(M, 7)`` -> ``(N, M)``."""
    a = _check_boxes(boxes_a, 'boxes_a')
    b = _check_boxes(boxes_b, 'boxes_b')
    out = np.empty((a.shape[0], b.shape[0]), dtype=np.float64)
    _iou_matrix(a, b, True, out)
    return out
