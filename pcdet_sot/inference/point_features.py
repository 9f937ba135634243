"""The valid points' PFN inputs of a PillarVFE-family VFE in one numba pass, and the per-pillar
max of the PFN's outputs (inference, CPU).

:meth:`PillarVFE.valid_point_features` builds the rows with about twenty tensor operations
(the mask, its nonzero, gathers of the points, the pillar means and centres, a concatenation,
the pyramid levels), each a pass over all the points of a batch and, at batch 1, each a
per-operation cost larger than its arithmetic. :func:`valid_point_features` writes the same
rows in one pass: the same float32 operations in the same order (pillar sums in slot order,
then divisions; the pyramid levels as in
:func:`~pcdet_sot.models.vfe.pyramid_pillar_vfe.pyramid_encode`), so the rows are equal to the
tensor form up to the last bit of the distance column (``WITH_DISTANCE``: a square root of a
sum of three squares, which torch may order differently).

:func:`kernel_applies` names the VFEs it reproduces: :class:`PillarVFE` and
:class:`PyramidPillarVFE` themselves or subclasses that keep their feature code (a subclass
with its own ``encode`` or point features runs its own tensor code).

:func:`pillar_max` is :func:`pcdet_sot.inference.pfn.pfn_points`' max over each pillar's rows
on CPU tensors (bit-equal to the ``scatter_reduce`` form, which costs several passes).
"""
import numba
import numpy as np
import torch

from ..models.vfe.pillar_vfe import PillarVFE
from ..models.vfe.pyramid_pillar_vfe import PyramidPillarVFE

_FEATURE_METHODS = ('_branch_inputs', '_encoded', 'valid_point_features', 'num_encoded_features')


def _encoding_bits(vfe):
    """0 for the identity encoding, ``BITS`` for the pyramid one, None for another encoding."""
    if type(vfe).encode is PillarVFE.encode:
        return 0
    if type(vfe).encode is PyramidPillarVFE.encode and type(vfe).num_encoded_features is \
            PyramidPillarVFE.num_encoded_features:
        return int(vfe.bits)
    return None


def kernel_applies(vfe):
    """Whether :func:`valid_point_features` reproduces ``vfe.valid_point_features``."""
    if not isinstance(vfe, PillarVFE) or _encoding_bits(vfe) is None:
        return False
    base = PyramidPillarVFE if isinstance(vfe, PyramidPillarVFE) else PillarVFE
    return all(getattr(type(vfe), m) is getattr(base, m) for m in _FEATURE_METHODS)


@numba.njit(cache=True)
def _features(voxels, num_points, coords, voxel_size, range_min, use_abs, with_distance, bits):
    m_count, slots, channels = voxels.shape
    half = voxel_size / np.float32(2)
    total = 0
    for m in range(m_count):
        total += min(max(num_points[m], 0), slots)
    raw = channels + 6 - (0 if use_abs else 3) + (1 if with_distance else 0)
    width = raw * (bits + 1)
    out = np.empty((total, width), dtype=np.float32)
    pillar_index = np.empty(total, dtype=np.int64)
    row_values = np.empty(raw, dtype=np.float32)
    row = 0
    for m in range(m_count):
        valid = min(max(num_points[m], 0), slots)
        if valid == 0:
            continue
        count = np.float32(max(num_points[m], 1))
        sx, sy, sz = np.float32(0), np.float32(0), np.float32(0)
        for p in range(valid):
            sx += voxels[m, p, 0]
            sy += voxels[m, p, 1]
            sz += voxels[m, p, 2]
        mean = (sx / count, sy / count, sz / count)
        centre = (np.float32(coords[m, 3]) * voxel_size[0] + half[0] + range_min[0],
                  np.float32(coords[m, 2]) * voxel_size[1] + half[1] + range_min[1],
                  np.float32(coords[m, 1]) * voxel_size[2] + half[2] + range_min[2])
        for p in range(valid):
            k = 0
            for c in range(0 if use_abs else 3, channels):
                row_values[k] = voxels[m, p, c]
                k += 1
            for a in range(3):
                row_values[k] = voxels[m, p, a] - mean[a]
                k += 1
            for a in range(3):
                row_values[k] = voxels[m, p, a] - centre[a]
                k += 1
            if with_distance:
                x, y, z = voxels[m, p, 0], voxels[m, p, 1], voxels[m, p, 2]
                row_values[k] = np.sqrt(x * x + y * y + z * z)
            for c in range(raw):
                residual = row_values[c]
                for i in range(bits):
                    scale = np.float32(2.0 ** (bits - i))
                    q = np.float32(np.rint(residual / scale))
                    out[row, c * (bits + 1) + i] = q
                    residual = residual - scale * q
                out[row, c * (bits + 1) + bits] = residual
            pillar_index[row] = m
            row += 1
    return out, pillar_index


def valid_point_features(vfe, batch_dict):
    """``vfe.valid_point_features(batch_dict)`` (CPU tensors) in one pass: ``(N, C_in)`` rows,
    ``(N,)`` pillar index. Raises for a VFE that :func:`kernel_applies` rejects."""
    if not kernel_applies(vfe):
        raise TypeError(f'{type(vfe).__name__} has its own point features or encoding: use its valid_point_features')
    voxels = batch_dict['voxels']
    if voxels.dim() != 3 or voxels.shape[2] != vfe.num_raw_features:
        raise ValueError(f"voxels must be (M, P, {vfe.num_raw_features}), got {tuple(voxels.shape)}")
    rows, pillar_index = _features(
        np.ascontiguousarray(voxels.detach().cpu().numpy(), dtype=np.float32),
        np.ascontiguousarray(batch_dict['voxel_num_points'].cpu().numpy()),
        np.ascontiguousarray(batch_dict['voxel_coords'].cpu().numpy()),
        vfe.voxel_size.cpu().numpy(), vfe.range_min.cpu().numpy(), bool(vfe.use_absolute_xyz),
        bool(vfe.with_distance), _encoding_bits(vfe))
    return torch.from_numpy(rows), torch.from_numpy(pillar_index)


@numba.njit(cache=True)
def _pillar_max(values, pillar_index, num_pillars):
    rows, channels = values.shape
    out = np.full((num_pillars, channels), -np.inf, dtype=values.dtype)
    for i in range(rows):
        p = pillar_index[i]
        for c in range(channels):
            if values[i, c] > out[p, c]:
                out[p, c] = values[i, c]
    for p in range(num_pillars):
        for c in range(channels):
            if not np.isfinite(out[p, c]):
                out[p, c] = 0
    return out


def pillar_max(values, pillar_index, num_pillars):
    """Per pillar the max of its rows of ``values`` (N, C) float32 CPU, ``pillar_index`` (N,)
    in ``[0, num_pillars)``; 0 for a pillar with no row (and where the max is not finite)."""
    return torch.from_numpy(_pillar_max(np.ascontiguousarray(values.numpy()),
                                        np.ascontiguousarray(pillar_index.numpy()), int(num_pillars)))
