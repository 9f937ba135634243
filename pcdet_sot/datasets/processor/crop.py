"""Template and search crops.

Template: points inside the (enlarged) reference box, in the box-canonical frame.
Search: points inside the axis-aligned ``POINT_CLOUD_RANGE`` around a centre; x, y are shifted
by the centre. z stays absolute (the range's z bounds are LiDAR heights) or, with
``reference_z`` (DATA_CONFIG ``SEARCH_FRAME_Z: previous_box``), is shifted by the centre's z too
(the range's z bounds are then heights relative to the reference box).

:class:`ScanWindow`: the rows of one scan inside a world box, for the crops that follow inside
it. A tracker step crops the search area, then the new template, which lies within it: with the
window, only the first of them tests every point of the scan.

:class:`ScanIndex`: one scan's points binned on an x-y grid, for many crops of the same scan
(``track_batch``). A crop of the whole scan (:func:`crop_axis_aligned`) tests every point; ``track_batch`` crops each scan twice per tracker (the search area, then the new
template), 256 passes over 123k points per step at 128 objects. :class:`ScanIndex` sorts the
points into cells once (a stable counting sort: one pass to count, one to place) and a crop then
tests only the points of the cells its window overlaps (widened by a millimetre, so float
rounding at a cell edge cannot lose a point), in their original order: the crop equals
the whole-scan crop row for row. Points with a non-finite x or y sit in a bucket every crop
tests (and rejects, as the whole-scan test does).
"""
import numba
import numpy as np


DEFAULT_CELL = 1.0   # metres (ScanIndex); a search area of the small configs covers about 7 x 7 cells
MAX_CELLS_PER_AXIS = 1024
EDGE_MARGIN = 1e-3   # metres added to a crop window before its cells are chosen (float rounding at a cell edge)
_NO_CROP = (np.ones(3), np.zeros(3), np.zeros(3))   # ScanWindow's first crop when none is asked: an empty window


@numba.njit(inline='always')
def _put_shifted(out, k, points, i, shift):
    """``out[k] = points[i]`` with xyz less ``shift`` (inlined into the crop loops)."""
    out[k, 0] = points[i, 0] - shift[0]
    out[k, 1] = points[i, 1] - shift[1]
    out[k, 2] = points[i, 2] - shift[2]
    for j in range(3, points.shape[1]):
        out[k, j] = points[i, j]


@numba.njit(cache=True, nogil=True)
def _crop_rows(points, rows, lo, hi, shift):
    """The rows of ``points`` with ``lo <= p[:3] - shift < hi``, returned shifted (columns past
    3 copied): among ``rows`` (in that order), or every row when ``rows`` is None (one kernel,
    compiled for each; the test stays written out in the loop: a helper function for it made the
    loop 15x slower)."""
    n = points.shape[0] if rows is None else rows.shape[0]
    keep = np.zeros(n, dtype=np.bool_)  # a mask, not an (n, c) buffer: no large allocation per scan
    k = 0
    for r in range(n):
        i = r if rows is None else rows[r]
        x = points[i, 0] - shift[0]
        if not (x >= lo[0] and x < hi[0]):
            continue
        y = points[i, 1] - shift[1]
        if not (y >= lo[1] and y < hi[1]):
            continue
        z = points[i, 2] - shift[2]
        if z >= lo[2] and z < hi[2]:
            keep[r] = True
            k += 1
    c = points.shape[1]
    out = np.empty((k, c), dtype=points.dtype)
    k = 0
    for r in range(n):
        if keep[r]:
            i = r if rows is None else rows[r]
            _put_shifted(out, k, points, i, shift)
            k += 1
    return out


@numba.njit(cache=True, nogil=True)
def _box_rows(points, rows, lo, hi, box, half, rotation):
    """:func:`crop_template`'s points in one pass: the rows of ``points`` (among ``rows``, or
    every row when ``rows`` is None) inside the axis-aligned pre-cut ``[lo, hi)`` and the box of
    centre ``box[:3]``, heading ``box[6]`` and half sizes ``half`` (float64, borders inclusive, as
    :func:`~pcdet_sot.utils.box_utils.points_in_box`), returned in the box frame as
    :func:`~pcdet_sot.utils.box_utils.world_to_box_points` computes it: the centre subtracted in
    float32, then rotated by the float32 ``rotation`` (cos, sin of minus the heading)."""
    n = points.shape[0] if rows is None else rows.shape[0]
    cos, sin = np.cos(-box[6]), np.sin(-box[6])
    keep = np.zeros(n, dtype=np.bool_)
    k = 0
    for r in range(n):
        i = r if rows is None else rows[r]
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        if not (x >= lo[0] and x < hi[0] and y >= lo[1] and y < hi[1] and z >= lo[2] and z < hi[2]):
            continue
        dz = z - box[2]
        if dz > half[2] or dz < -half[2]:
            continue
        dx, dy = x - box[0], y - box[1]
        lx = dx * cos - dy * sin
        if lx > half[0] or lx < -half[0]:
            continue
        ly = dx * sin + dy * cos
        if -half[1] <= ly <= half[1]:
            keep[r] = True
            k += 1
    c = points.shape[1]
    out = np.empty((k, c), dtype=np.float32)
    centre = box[:3].astype(np.float32)
    k = 0
    for r in range(n):
        if keep[r]:
            i = r if rows is None else rows[r]
            x, y = points[i, 0] - centre[0], points[i, 1] - centre[1]
            out[k, 0] = x * rotation[0] - y * rotation[1]
            out[k, 1] = x * rotation[1] + y * rotation[0]
            out[k, 2] = points[i, 2] - centre[2]
            for j in range(3, c):
                out[k, j] = points[i, j]
            k += 1
    return out


@numba.njit(cache=True, nogil=True)
def _rows_in_window(points, rows, lo, hi, crop_lo, crop_hi, shift):
    """The rows of ``points`` with ``lo <= p[:3] < hi``, in order (among ``rows``, or every row
    when ``rows`` is None), and in the same pass :func:`_crop_rows` of them for the crop window
    ``[crop_lo, crop_hi) + shift``, which lies inside (an empty window, lo > hi: no rows)."""
    n = points.shape[0] if rows is None else rows.shape[0]
    keep = np.zeros(n, dtype=np.int8)   # 1: in the window; 2: in the crop too
    k = kc = 0
    for r in range(n):
        i = r if rows is None else rows[r]
        if lo[0] <= points[i, 0] < hi[0] and lo[1] <= points[i, 1] < hi[1] and lo[2] <= points[i, 2] < hi[2]:
            keep[r] = 1
            k += 1
            x, y, z = points[i, 0] - shift[0], points[i, 1] - shift[1], points[i, 2] - shift[2]
            if crop_lo[0] <= x < crop_hi[0] and crop_lo[1] <= y < crop_hi[1] and crop_lo[2] <= z < crop_hi[2]:
                keep[r] = 2
                kc += 1
    c = points.shape[1]
    out = np.empty(k, dtype=np.int32)
    crop = np.empty((kc, c), dtype=points.dtype)
    k = kc = 0
    for r in range(n):
        if keep[r]:
            i = r if rows is None else rows[r]
            out[k] = i
            k += 1
            if keep[r] == 2:
                _put_shifted(crop, kc, points, i, shift)
                kc += 1
    return out, crop


@numba.njit(cache=True, nogil=True)
def _xy_extent(points):
    """``(x0, y0, x1, y1)`` of the rows with a finite x and y (zeros when there is none)."""
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(points.shape[0]):
        x, y = points[i, 0], points[i, 1]
        if np.isfinite(x) and np.isfinite(y):
            x0, x1 = min(x0, x), max(x1, x)
            y0, y1 = min(y0, y), max(y1, y)
    if x0 > x1:
        return 0.0, 0.0, 0.0, 0.0
    return x0, y0, x1, y1


@numba.njit(cache=True, nogil=True)
def _bin(points, x0, y0, cell, nx, ny):
    """A stable counting sort of the rows by cell (row-major, ``nx`` cells per grid row; the rows
    with a non-finite x or y last): ``(order, starts)``, cell ``c`` holding ``order[starts[c]:starts[c + 1]]``."""
    n = points.shape[0]
    rest = nx * ny
    cells = np.empty(n, dtype=np.int32)
    starts = np.zeros(rest + 2, dtype=np.int64)
    for i in range(n):
        x, y = points[i, 0], points[i, 1]
        c = rest
        if np.isfinite(x) and np.isfinite(y):
            cx = min(max(int((x - x0) / cell), 0), nx - 1)
            cy = min(max(int((y - y0) / cell), 0), ny - 1)
            c = cy * nx + cx
        cells[i] = c
        starts[c + 1] += 1
    for c in range(rest + 1):
        starts[c + 1] += starts[c]
    fill = starts[:-1].copy()
    order = np.empty(n, dtype=np.int32)
    for i in range(n):
        order[fill[cells[i]]] = i
        fill[cells[i]] += 1
    return order, starts


@numba.njit(cache=True, nogil=True)
def _cell_range(low, high, origin, cell, count):
    """The cells ``[first, last]`` that a world interval ``[low, high]`` widened by
    :data:`EDGE_MARGIN` overlaps, clamped to the grid (first > last: none)."""
    a = min(max((low - EDGE_MARGIN - origin) / cell, -1.0), count + 1.0)
    b = min(max((high + EDGE_MARGIN - origin) / cell, -1.0), count + 1.0)
    return max(int(np.floor(a)), 0), min(int(np.floor(b)), count - 1)


@numba.njit(cache=True, nogil=True)
def _window_rows(order, starts, x0, y0, cell, nx, ny, lo, hi, shift):
    """The indexed rows a crop must test (unsorted): those of the cells its window overlaps
    and those with a non-finite x or y."""
    fx, lx = _cell_range(lo[0] + shift[0], hi[0] + shift[0], x0, cell, nx)
    fy, ly = _cell_range(lo[1] + shift[1], hi[1] + shift[1], y0, cell, ny)
    rest = nx * ny
    if fx > lx:   # the window misses the grid in x
        fy, ly = 0, -1
    total = starts[rest + 1] - starts[rest]
    for cy in range(fy, ly + 1):
        total += starts[cy * nx + lx + 1] - starts[cy * nx + fx]
    rows = np.empty(total, dtype=np.int32)
    k = 0
    for cy in range(fy, ly + 1):   # the cells of one grid row lie next to each other in ``order``
        for j in range(starts[cy * nx + fx], starts[cy * nx + lx + 1]):
            rows[k] = order[j]
            k += 1
    for j in range(starts[rest], starts[rest + 1]):
        rows[k] = order[j]
        k += 1
    return rows


class ScanIndex:
    """``points`` (N, C >= 3) float32 binned into ``cell``-metre x-y cells (at most
    :data:`MAX_CELLS_PER_AXIS` per axis: a larger extent gets larger cells). The crop functions
    of this module take it in place of the points array."""

    def __init__(self, points, cell=DEFAULT_CELL):
        if not cell > 0:
            raise ValueError(f'ScanIndex cell must be > 0 metres, got {cell}')
        self.points = _as_points(points)
        x0, y0, x1, y1 = _xy_extent(self.points)
        self.origin = np.array([x0, y0], dtype=np.float64)
        extent = np.array([x1 - x0, y1 - y0], dtype=np.float64)
        self.cell = float(max(cell, *(extent / MAX_CELLS_PER_AXIS)))
        self.shape = tuple(int(e / self.cell) + 1 for e in extent)
        self.order, self.starts = _bin(self.points, x0, y0, self.cell, *self.shape)

    def rows_near(self, lo, hi, shift=None):
        """The rows a crop of the window ``[lo, hi) + shift`` must test, in their original order."""
        shift = np.zeros(3) if shift is None else shift
        rows = _window_rows(self.order, self.starts, self.origin[0], self.origin[1], self.cell,
                            self.shape[0], self.shape[1], lo, hi, shift)
        rows.sort()   # the original point order (numpy's sort: numba's is several times slower)
        return rows

    def source(self, lo, hi, shift):
        """:func:`crop_source` of the indexed points."""
        return self.points, self.rows_near(lo, hi, shift)


class ScanWindow:
    """The rows of a scan (an (N, C) array or a :class:`ScanIndex`) inside the world box
    ``[lo, hi)``, for the crops that follow inside it. A crop whose window lies inside the box by
    :data:`EDGE_MARGIN` tests only these rows, kept in scan order, so it returns the whole-scan
    crop row for row; any other crop is one of the scan itself. The crop functions of this
    module take it in place of the points array.

    ``first_crop``: ``(lo, hi, shift)`` of an axis-aligned crop inside the box by EDGE_MARGIN,
    made in the same pass as the rows: :attr:`first_crop` is then
    ``crop_axis_aligned(scan, lo, hi, shift)`` (None when not given)."""

    def __init__(self, scan, lo, hi, first_crop=None):
        self.scan = scan
        self.lo, self.hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in (lo, hi))
        indexed = isinstance(scan, ScanIndex)
        self.points = scan.points if indexed else _as_points(scan)
        crop = _NO_CROP if first_crop is None else tuple(np.asarray(v, dtype=np.float64).reshape(3) for v in first_crop)
        if first_crop is not None and not self._holds(crop[0], crop[1], crop[2]):
            raise ValueError(f'ScanWindow: the first crop {crop} does not lie inside the window [{self.lo}, {self.hi})')
        self.rows, made = _rows_in_window(self.points, scan.rows_near(self.lo, self.hi) if indexed else None,
                                           self.lo, self.hi, *crop)
        self.first_crop = None if first_crop is None else made

    def _holds(self, lo, hi, shift):
        return np.all(lo + shift - EDGE_MARGIN >= self.lo) and np.all(hi + shift + EDGE_MARGIN <= self.hi)

    def source(self, lo, hi, shift):
        """:func:`crop_source` of the scan: the window's rows for a crop inside it."""
        if self._holds(lo, hi, shift):
            return self.points, self.rows
        return crop_source(self.scan, lo, hi, shift)


def _as_points(points):
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, C>=3), got shape {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float32)


def crop_axis_aligned(points, lo, hi, shift=(0.0, 0.0, 0.0)):
    """Points with ``lo <= xyz - shift < hi`` (per axis), returned with ``xyz - shift``.
    ``points``: an (N, C) array, or a :class:`ScanIndex` or :class:`ScanWindow` of one (the same
    rows, fewer tested)."""
    lo, hi, shift = (np.asarray(v, dtype=np.float64).reshape(3) for v in (lo, hi, shift))
    return _crop_rows(*crop_source(points, lo, hi, shift), lo, hi, shift)


def crop_source(points, lo, hi, shift):
    """``(points (N, C) float32, rows)``: what a crop of the window ``[lo, hi) + shift`` ((3,)
    float64 each) tests: the rows ``rows`` of the array (in scan order), or all of them when
    ``rows`` is None. ``points``: an array, a :class:`ScanIndex` or a :class:`ScanWindow`."""
    if isinstance(points, (ScanIndex, ScanWindow)):
        return points.source(lo, hi, shift)
    return _as_points(points), None


def enlarge_box(box, scale=1.0, offset=0.0):
    """Copy of ``box`` with size ``size * scale + offset`` (offset in metres, whole extent)."""
    box = np.asarray(box, dtype=np.float64).reshape(7).copy()
    box[3:6] = box[3:6] * scale + offset
    if np.any(box[3:6] <= 0):
        raise ValueError(f"enlarged box has a non-positive size {box[3:6]} (scale {scale}, offset {offset})")
    return box


def precut_half(size):
    """Half extents (x, y, z) of the axis-aligned window around a box centre that holds a box of
    ``size`` (l, w, h) at any heading: its circumscribed square, widened by a millimetre."""
    size = np.asarray(size, dtype=np.float64).reshape(3)
    half_xy = 0.5 * np.hypot(size[0], size[1]) + 1e-3
    return np.array([half_xy, half_xy, 0.5 * size[2] + 1e-3])


def crop_template(points, box, scale=1.0, offset=0.0):
    """Points inside ``box`` enlarged to ``size * scale + offset``, moved to the canonical frame
    of ``box`` (origin at its centre, x along its heading). ``(N, C)`` -> ``(K, C)`` float32.
    ``points``: an array, a :class:`ScanIndex` or a :class:`ScanWindow`."""
    big = enlarge_box(box, scale, offset)
    reach = precut_half(big[3:6])   # cheap axis-aligned pre-cut before the exact rotated test
    lo, hi = big[:3] - reach, big[:3] + reach
    heading = -big[6]
    rotation = np.array([np.cos(heading), np.sin(heading)], dtype=np.float32)   # numpy's, as world_to_box_points
    return _box_rows(*crop_source(points, lo, hi, np.zeros(3)), lo, hi, big, big[3:6] / 2, rotation)


def crop_search(points, center_xyz, point_cloud_range, reference_z=False):
    """Points of the search area: shifted by :func:`search_center_of` ``(center_xyz, reference_z)``,
    filtered to ``point_cloud_range`` ``[x0, y0, z0, x1, y1, z1]`` (in the search frame)."""
    pcr = np.asarray(point_cloud_range, dtype=np.float64).reshape(6)
    return crop_axis_aligned(points, pcr[:3], pcr[3:], search_center_of(center_xyz, reference_z))


def search_window(points, center_xyz, point_cloud_range, reach=(0.0, 0.0, 0.0), reference_z=False):
    """A :class:`ScanWindow` of the search area of :func:`crop_search`, widened by ``reach``
    (x, y, z half extents: a template crop centred anywhere in the area then lies inside too)
    and by twice :data:`EDGE_MARGIN` (the search crop itself lies inside), with that search crop
    as its :attr:`~ScanWindow.first_crop`."""
    pcr = np.asarray(point_cloud_range, dtype=np.float64).reshape(6)
    widen = np.asarray(reach, dtype=np.float64).reshape(3) + 2 * EDGE_MARGIN
    shift = search_center_of(center_xyz, reference_z)
    return ScanWindow(points, pcr[:3] + shift - widen, pcr[3:] + shift + widen, (pcr[:3], pcr[3:], shift))


def search_center_of(center_xyz, reference_z=False):
    """The world offset of a search frame centred at ``center_xyz``: ``(x, y, 0)``, or ``(x, y, z)``
    with ``reference_z``. Idempotent: an offset maps to itself."""
    center = np.asarray(center_xyz, dtype=np.float64).reshape(-1)
    return np.array([center[0], center[1], center[2] if reference_z else 0.0])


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
