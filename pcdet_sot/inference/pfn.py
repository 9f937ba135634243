"""The PFN of :class:`~pcdet_sot.models.vfe.pillar_vfe.PillarVFE` at inference (eval mode).

A PFN layer's own forward multiplies every one of the ``MAX_POINTS_PER_VOXEL`` slots of every
pillar, most of them padding in a sparse search area,
then gathers the valid rows for the BatchNorm and scatters them back for the max. Two
inference forms of the same layers:

- :func:`pfn_valid_points`: Linear and BatchNorm folded into one affine map, then the activation
  (in place) on the valid points only, and a per-pillar max: the layer's forward on the same
  rows, but for the rounding of the folded product (the values agree to float rounding);
- :func:`pfn_dense`: all slots with a mask and fixed shapes, the BatchNorm folded into the
  Linear (one affine map): the form the ONNX export uses (equal up to float rounding).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..models.vfe.pillar_vfe import PillarVFE
from .pfn_product import BLOCK_ROWS, fused_product_applies, product_applies, product_max, row_blocks
from .point_features import pillar_max


def pillar_vfe_family(vfe):
    """PillarVFE or a subclass that keeps its forward (PyramidPillarVFE changes only the encoding):
    the VFEs whose PFN this module can run."""
    return isinstance(vfe, PillarVFE) and type(vfe).forward is PillarVFE.forward


def _check_eval(layer):
    if layer.training:
        raise RuntimeError('the inference PFN needs the VFE in eval mode (BatchNorm with running statistics)')


def folded_affine(layer, columns=None):
    """``(weight (C, Cin), bias (C,))`` of a PFN layer's Linear followed by its eval BatchNorm;
    ``columns``: (Cin,) the input column each column of the rows it multiplies holds, when they
    come in another order (the weight's columns are then taken in that order)."""
    _check_eval(layer)
    weight = layer.linear.weight if columns is None else layer.linear.weight[:, columns]
    bias = layer.linear.bias if layer.linear.bias is not None else weight.new_zeros(weight.shape[0])
    norm = layer.norm
    if norm is None:
        return weight, bias
    if norm.running_mean is None or norm.running_var is None:
        raise ValueError('the PFN BatchNorm keeps no running statistics (track_running_stats=False): '
                         'it cannot be folded for inference')
    scale = torch.rsqrt(norm.running_var + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight
    shift = -norm.running_mean * scale
    if norm.bias is not None:
        shift = shift + norm.bias
    return weight * scale[:, None], bias * scale + shift


def _pillar_max(values, pillar_index, num_pillars):
    """Per pillar the max of its rows of ``values`` (N, C); 0 for a pillar with no row (float32
    CPU tensors: the numba loop of :mod:`pcdet_sot.inference.point_features`, the same values)."""
    if values.device.type == 'cpu' and values.dtype == torch.float32 and not values.requires_grad:
        return pillar_max(values, pillar_index, num_pillars)
    out = values.new_full((num_pillars, values.shape[1]), float('-inf'))
    out.scatter_reduce_(0, pillar_index[:, None].expand_as(values), values, 'amax')
    return torch.where(torch.isfinite(out), out, torch.zeros_like(out))


def pfn_valid_points(layers, features, mask):
    """The PFN layers (eval) on the valid points only.

    Args:
        layers: the ``PFNLayer`` list of a PillarVFE (``vfe.pfn_layers``).
        features: (M, P, Cin) per-slot point features; mask: (M, P) bool, the valid slots.
    Returns:
        (M, C) pillar features (0 for a pillar without points).
    """
    return pfn_points(layers, features[mask], mask.nonzero()[:, 0], features.shape[0])


def _activate_(act, y):
    """``act(y)``, in place for the built-in activations (``y`` is the layer's own output)."""
    if isinstance(act, nn.LeakyReLU):
        return F.leaky_relu_(y, act.negative_slope)
    if isinstance(act, nn.ReLU):
        return y.relu_()
    return act(y)


def pfn_points(layers, x, pillar_index, num_pillars, columns=None, fused_product=False):
    """:func:`pfn_valid_points` on the valid points' rows ``x`` (N, Cin) with their pillar
    index (N,), as :meth:`PillarVFE.valid_point_features` returns them; (num_pillars, C).
    ``columns``: (Cin,) the column of those rows that each column of ``x`` holds, when ``x``
    has them in another order (:func:`pcdet_sot.inference.point_features.pfn_inputs`).
    ``fused_product``: the last layer in blocks through a oneDNN-fused graph where
    :func:`pcdet_sot.inference.pfn_product.product_applies` (equal up to float rounding)."""
    for depth, layer in enumerate(layers):
        weight, bias = folded_affine(layer, columns if depth == 0 else None)
        if layer.last_vfe and fused_product and product_applies(layer.act, x):
            return product_max(layer.act, row_blocks(x, pillar_index), weight, bias, num_pillars)
        y = _activate_(layer.act, torch.addmm(bias, x, weight.t()))
        pillar_max = _pillar_max(y, pillar_index, num_pillars)
        if layer.last_vfe:
            return pillar_max
        x = torch.cat([y, pillar_max[pillar_index]], dim=1)
    raise ValueError('the PFN has no last layer')


def streams(layers, num_rows):
    """:func:`pfn_streamed` applies: a single PFN layer (eval) whose product of ``num_rows`` rows
    runs fused (:func:`pcdet_sot.inference.pfn_product.fused_product_applies`)."""
    return len(layers) == 1 and layers[0].last_vfe and fused_product_applies(layers[0].act, num_rows)


def pfn_streamed(layers, point_rows, num_pillars, columns=None):
    """:func:`pfn_points` of a single-layer PFN (:func:`streams`) on the rows of ``point_rows``
    (a :class:`~pcdet_sot.inference.point_features.PointRows`), made a block at a time and each
    multiplied and maxed while it is in cache (the fused product): (num_pillars, C)."""
    weight, bias = folded_affine(layers[0], columns)
    return product_max(layers[0].act, point_rows.blocks(BLOCK_ROWS), weight, bias, num_pillars)


def pfn_dense(layers, features, mask):
    """The PFN layers (eval) on all slots, padding masked, BatchNorm folded: the result of
    :func:`pfn_valid_points` with fixed shapes (no data-dependent indexing), for export. Layers
    in OpenPCDet's mode (``mask_padded_slots`` False) keep every slot in the max, as their forward."""
    x = features
    for layer in layers:
        valid = mask[..., None] if layer.mask_padded_slots else torch.ones_like(mask[..., None])
        weight, bias = folded_affine(layer)
        y = layer.act(F.linear(x, weight, bias))
        pillar_max = y.masked_fill(~valid, float('-inf')).max(dim=1)[0]
        pillar_max = torch.where(torch.isfinite(pillar_max), pillar_max, torch.zeros_like(pillar_max))
        if layer.last_vfe:
            return pillar_max
        y = y.masked_fill(~valid, 0.0)
        x = torch.cat([y, pillar_max[:, None, :].expand_as(y)], dim=2)
    raise ValueError('the PFN has no last layer')
