"""Multiply-accumulate counts (``torch.utils.flop_counter``; FLOPs = 2 x MACs).

The counter sees matmuls, convolutions and attention kernels; normalisations, activations,
softmax and indexing are not counted (the usual convention of MAC tables). PyTorch has no
formula for the CPU attention kernel, so the one of the CUDA kernels is registered for it, nor
for the int8 dynamic Linear (``TEST.FAST_PATH.PRECISION: int8``), which counts as the Linear it replaces.
"""
import math

import torch
from torch.utils import flop_counter



def _sdpa_flops(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs):
    """FLOPs of softmax(Q K^T) V: two batched matmuls, (B, H, Lq, D) x (B, H, Lk, D / Dv)."""
    bsz, heads, len_q, dim = query_shape
    len_k, dim_v = key_shape[2], value_shape[3]
    return 2 * bsz * heads * len_q * len_k * (dim + dim_v)


_CPU_SDPA = getattr(torch.ops.aten, '_scaled_dot_product_flash_attention_for_cpu', None)
if _CPU_SDPA is not None and _CPU_SDPA not in flop_counter.flop_registry:
    flop_counter.register_flop_formula(_CPU_SDPA)(_sdpa_flops)


def _int8_linear_flops(input_shape, packed_weight, *args, out_shape=None, **kwargs):
    """FLOPs of ``quantized::linear_dynamic``: (..., K) x (K, N), as the float Linear's addmm."""
    return 2 * math.prod(input_shape) * out_shape[-1]


_INT8_LINEAR = getattr(torch.ops.quantized, 'linear_dynamic', None)
if _INT8_LINEAR is not None and _INT8_LINEAR not in flop_counter.flop_registry:
    flop_counter.register_flop_formula(_INT8_LINEAR)(_int8_linear_flops)


@torch.no_grad()
def count_module_macs(model, batch_dict):
    """Run ``model(batch_dict)`` once (eval mode) and return ``{module path: MACs}``.

    Paths are ``''`` for the whole model and the dotted child names (``'backbone_2d'``,
    ``'head.encoder.0'``, ...); a module applied to both branches counts both calls.
    """
    was_training = model.training
    model.eval()
    with flop_counter.FlopCounterMode(display=False, depth=None) as counter:
        model(batch_dict)
    model.train(was_training)
    root = type(model).__name__
    macs = {}
    for path, per_op in counter.get_flop_counts().items():
        if path == 'Global':
            continue
        name = '' if path == root else path[len(root) + 1:]
        macs[name] = sum(per_op.values()) // 2
    macs[''] = counter.get_total_flops() // 2
    return macs
