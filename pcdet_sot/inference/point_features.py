"""The valid points' PFN inputs of a PillarVFE-family VFE in one numba pass, and the per-pillar
max of the PFN's outputs (inference, CPU).

:meth:`PillarVFE.valid_point_features` builds the rows with about fifteen tensor operations
before the encoding (the mask, its nonzero, gathers of the points, the pillar means and
centres, a concatenation), each a pass over all the points of a batch and, at batch 1, each a
per-operation cost larger than its arithmetic. :func:`valid_point_features` writes the same
unencoded rows in one numba pass, with the same float32 operations in the same order (pillar
sums in slot order, then divisions), and then applies the VFE's own ``encode`` to them: the
rows are equal to the tensor form up to the last bit of the distance column (``WITH_DISTANCE``:
a square root of a sum of three squares, which torch may order differently).

:func:`kernel_applies` names the VFEs it reproduces: PillarVFE and its subclasses that keep its
point inputs (a subclass with its own ``_branch_inputs``, ``_encoded`` or
``valid_point_features`` runs its own tensor code).

:func:`pfn_inputs` is what the sparse VFE feeds the PFN: the same rows, but for the pyramid
encoding of :class:`~pcdet_sot.models.vfe.pyramid_pillar_vfe.PyramidPillarVFE` encoded by the
same pass and laid out level by level (column ``level * C + channel``, where ``pyramid_encode``
puts a channel's levels side by side: that layout costs a gathering copy of the widest tensor
of the VFE), with the column order that the PFN's first Linear then takes its weight in. The
levels are ``pyramid_encode``'s float32 operations on the same values (a division by a power of
two is the product with its inverse, exactly), bit for bit; for the 128 objects of one scan the
pass took 30 ms on one thread where the unencoded pass and torch's level-by-level encoding took
40 (2026-12-19, the AMD machine of docs/benchmarks.md), and with the level loop compiled
unrolled (the scales passed as a tuple) the search rows of 64 of them 9.5 ms against 13.4-16
(2026-12-20). :class:`PointRows` makes the rows whole or a block at a time: a single-layer
PFN then multiplies and maxes each block while it is in cache (:func:`pcdet_sot.inference.pfn.pfn_streamed`).

:func:`pillar_max` is :func:`pcdet_sot.inference.pfn.pfn_points`' max over each pillar's rows
on CPU tensors (bit-equal to the ``scatter_reduce`` form, which costs several passes).
"""
import numba
import numpy as np
import torch

from ..models.vfe.pillar_vfe import PillarVFE
from ..models.vfe.pyramid_pillar_vfe import PyramidPillarVFE

_FEATURE_METHODS = ('_branch_inputs', '_encoded', 'valid_point_features')


def kernel_applies(vfe):
    """Whether :func:`valid_point_features` reproduces ``vfe.valid_point_features``: a PillarVFE
    whose point inputs are PillarVFE's (its ``encode`` may be its own: it is applied to the rows)."""
    return isinstance(vfe, PillarVFE) and all(getattr(type(vfe), m) is getattr(PillarVFE, m) for m in _FEATURE_METHODS)


@numba.njit(cache=True, nogil=True)
def _fill_rows(voxels, num_points, coords, voxel_size, range_min, use_abs, with_distance, scales,
               pillar, slot, out, pillar_index):
    """The valid points' rows from slot ``slot`` of pillar ``pillar`` on, written into ``out`` and
    ``pillar_index`` until they are full or the pillars end; returns ``(pillar, slot, rows written)``,
    where the next call goes on. ``scales``: the pyramid levels' scales, then the residual's (1)."""
    m_count, slots, channels = voxels.shape
    bits = len(scales) - 1
    half = voxel_size / np.float32(2)
    first = 0 if use_abs else 3
    raw = channels - first + 6 + (1 if with_distance else 0)
    stat = np.empty(6, dtype=np.float32)   # the pillar's mean xyz, then its centre xyz
    row, capacity, m = 0, out.shape[0], pillar
    while m < m_count and row < capacity:
        valid = min(max(num_points[m], 0), slots)
        stop = min(valid, slot + capacity - row)
        if stop > slot:   # a pillar's mean is taken over all its points, wherever the block starts
            count = np.float32(max(num_points[m], 1))
            for a in range(3):
                total_a = np.float32(0)
                for p in range(valid):
                    total_a += voxels[m, p, a]
                stat[a] = total_a / count
                stat[3 + a] = np.float32(coords[m, 3 - a]) * voxel_size[a] + half[a] + range_min[a]
        for p in range(slot, stop):
            k = 0
            for c in range(first, channels):
                out[row, k] = voxels[m, p, c]
                k += 1
            for a in range(6):
                out[row, k + a] = voxels[m, p, a % 3] - stat[a]
            if with_distance:
                x, y, z = voxels[m, p, 0], voxels[m, p, 1], voxels[m, p, 2]
                out[row, k + 6] = np.sqrt(x * x + y * y + z * z)
            # pyramid_encode's levels, level by level (column level * raw + channel). ``scales`` is
            # a tuple never empty, whose length compiles into the loop count, so the loop is
            # unrolled (with an array of scales: 3x slower)
            for c in range(raw):
                v = out[row, c]
                for i in range(bits):
                    q = np.rint(v * (np.float32(1) / scales[i]))   # halves to even, as torch.round; 1 / a
                    out[row, i * raw + c] = q                      # power of 2: the division, exactly
                    v = v - scales[i] * q
                out[row, bits * raw + c] = v
            pillar_index[row] = m
            row += 1
        if stop < valid:
            slot = stop
        else:
            m, slot = m + 1, 0
    return m, slot, row


class PointRows:
    """The valid points' PFN input rows of a PillarVFE-family VFE (:func:`kernel_applies`) on a
    branch dict, unencoded (``bits`` 0) or with the pyramid encoding of ``bits`` levels laid out
    level by level (:func:`pfn_inputs`): all at once (:meth:`whole`) or a block at a time
    (:meth:`blocks`), the rows of a batch of many objects then never held at once."""

    def __init__(self, vfe, batch_dict, bits=0):
        if not kernel_applies(vfe):
            raise TypeError(f'{type(vfe).__name__} has its own point features: use its valid_point_features')
        voxels = batch_dict['voxels']
        vfe.check_voxels(voxels)
        self.voxels = np.ascontiguousarray(voxels.detach().cpu().numpy(), dtype=np.float32)
        self.num_points = np.ascontiguousarray(batch_dict['voxel_num_points'].cpu().numpy())
        self.coords = np.ascontiguousarray(batch_dict['voxel_coords'].cpu().numpy())
        self.settings = (vfe.voxel_size.cpu().numpy(), vfe.range_min.cpu().numpy(), bool(vfe.use_absolute_xyz),
                         bool(vfe.with_distance), tuple(np.float32(2.0 ** (bits - i)) for i in range(bits + 1)))
        self.width = vfe.num_point_channels * (bits + 1)   # the kernel's columns: check_voxels fixed the input's
        self.count = int(np.clip(self.num_points, 0, self.voxels.shape[1]).sum())

    def _fill(self, pillar, slot, out, pillar_index):
        return _fill_rows(self.voxels, self.num_points, self.coords, *self.settings, pillar, slot, out, pillar_index)

    def whole(self):
        """``(rows (N, C) float32, pillar_index (N,) int64)`` tensors."""
        out, index = np.empty((self.count, self.width), dtype=np.float32), np.empty(self.count, dtype=np.int64)
        self._fill(0, 0, out, index)
        return torch.from_numpy(out), torch.from_numpy(index)

    def blocks(self, block_rows):
        """``(rows (n, C), pillar_index (n,))`` tensors of ``block_rows`` rows each, the last of
        fewer, in order; each block's buffers are overwritten by the next."""
        out, index = np.empty((block_rows, self.width), dtype=np.float32), np.empty(block_rows, dtype=np.int64)
        rows_t, index_t = torch.from_numpy(out), torch.from_numpy(index)
        pillar, slot, done = 0, 0, 0
        while done < self.count:
            pillar, slot, rows = self._fill(pillar, slot, out, index)
            if rows == 0:   # the counts and the pass disagree: never loop without progress
                raise RuntimeError(f'PointRows: {self.count - done} of {self.count} rows not found in the pillars')
            done += rows
            yield (rows_t, index_t) if rows == block_rows else (rows_t[:rows], index_t[:rows])


def valid_point_features(vfe, batch_dict):
    """``vfe.valid_point_features(batch_dict)`` (CPU tensors) in one pass: ``(N, C_in)`` rows,
    ``(N,)`` pillar index. Raises for a VFE that :func:`kernel_applies` rejects."""
    rows, pillar_index = PointRows(vfe, batch_dict).whole()
    return vfe.encode(rows), pillar_index


def level_major_columns(bits, channels):
    """(channels * (bits + 1),) long: for each column of the level-by-level pyramid of
    :func:`pfn_inputs` (column ``level * channels + channel``) the column of ``pyramid_encode`` it holds."""
    return torch.arange(channels * (bits + 1)).view(channels, bits + 1).t().reshape(-1)


def pfn_inputs(vfe, batch_dict):
    """The PFN's input rows (N, C_in), their pillar index (N,) and the order of their columns as
    a (C_in,) index into ``vfe.encode``'s columns, or None for that order itself: level by level
    for PyramidPillarVFE's own encoding (encoded by the numba pass), else ``vfe.encode``'s."""
    final = pfn_input_rows(vfe, batch_dict)
    if final is not None:
        return (*final[0].whole(), final[1])
    rows, pillar_index = PointRows(vfe, batch_dict).whole()
    return vfe.encode(rows), pillar_index, None


def pfn_input_rows(vfe, batch_dict):
    """``(PointRows, columns)`` when the numba pass makes the PFN's inputs themselves (``columns``
    as :func:`pfn_inputs` returns it): for PyramidPillarVFE's own encoding and PillarVFE's (none);
    None for a VFE with another encoding, whose rows then go through its ``encode``."""
    if isinstance(vfe, PyramidPillarVFE) and type(vfe).encode is PyramidPillarVFE.encode:
        point_rows = PointRows(vfe, batch_dict, vfe.bits)
        return point_rows, level_major_columns(vfe.bits, vfe.num_point_channels)
    if type(vfe).encode is PillarVFE.encode:
        return PointRows(vfe, batch_dict), None
    return None


@numba.njit(cache=True, nogil=True)
def _pillar_max_into(values, pillar_index, out):
    rows, channels = values.shape
    for i in range(rows):
        p = pillar_index[i]
        for c in range(channels):
            if values[i, c] > out[p, c]:
                out[p, c] = values[i, c]


@numba.njit(cache=True, nogil=True)
def _finite_or_zero(out):
    for p in range(out.shape[0]):
        for c in range(out.shape[1]):
            if not np.isfinite(out[p, c]):
                out[p, c] = 0


class PillarMax:
    """Per pillar the running max of the rows given to :meth:`add` (float32 CPU, ``pillar_index``
    (N,) in ``[0, num_pillars)``), as a (num_pillars, C) tensor from :meth:`result`: 0 for a
    pillar with no row (and where the max is not finite)."""

    def __init__(self, num_pillars, channels):
        self.out = np.full((int(num_pillars), int(channels)), -np.inf, dtype=np.float32)

    def add(self, values, pillar_index):
        _pillar_max_into(np.ascontiguousarray(values.numpy()), np.ascontiguousarray(pillar_index.numpy()), self.out)

    def result(self):
        _finite_or_zero(self.out)
        return torch.from_numpy(self.out)


def pillar_max(values, pillar_index, num_pillars):
    """Per pillar the max of its rows of ``values`` (N, C) float32 CPU, ``pillar_index`` (N,)
    in ``[0, num_pillars)``; 0 for a pillar with no row (and where the max is not finite)."""
    running = PillarMax(num_pillars, values.shape[1])
    running.add(values, pillar_index)
    return running.result()
