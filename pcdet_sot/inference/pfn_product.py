"""The last PFN layer on the CPU for many points: its product and activation as a oneDNN-fused
graph over blocks of rows, each block's per-pillar max taken while it is in cache.

For the many objects of a ``track_batch`` the PFN's input is hundreds of thousands of rows of
40 (the pyramid-encoded point features of the PillarTrack configs) and its product a matrix
product of inner size 40, then a pass for the activation and one for the max, over an output
of tens of megabytes. The fused graph (:func:`product_graph`: ``F.linear`` then the ReLU or
LeakyReLU, weight and bias as inputs, so one graph serves every checkpoint) takes less time
for the same rows (tools/bench_fusion.py, docs/benchmarks.md), and each block's output is
maxed while it is in cache. Rows past the last full block of :data:`BLOCK_ROWS`, and calls of
fewer rows (a single tracker's frame), take the plain product. Values agree with it to float
rounding. The blocks may be made as they are used (the VFE's rows of a ``track_batch``,
:meth:`pcdet_sot.inference.point_features.PointRows.blocks`): a block of rows is then made,
multiplied and maxed while it is in cache, and the rows of all the points are never written out.
"""
import threading

import torch
import torch.nn as nn
import torch.nn.functional as F

from .tracing import frozen_trace
from .point_features import PillarMax

BLOCK_ROWS = 8192   # a (BLOCK_ROWS, 32) float32 block is 1 MB
_GRAPHS = {}
_LOCK = threading.Lock()


class _Product(nn.Module):
    def __init__(self, act):
        super().__init__()
        self.act = act

    def forward(self, x, weight, bias):
        return self.act(F.linear(x, weight, bias))


def product_applies(act, x):
    """Whether :func:`product_max` runs ``x`` (N, C_in) through the fused graph: float32 CPU rows
    without gradients, at least one block of them, a ReLU or LeakyReLU, a torch with oneDNN."""
    return (x.device.type == 'cpu' and x.dtype == torch.float32 and not x.requires_grad
            and fused_product_applies(act, x.shape[0]))


def fused_product_applies(act, num_rows):
    """Whether a ReLU or LeakyReLU layer's product of ``num_rows`` float32 CPU rows (no gradients)
    runs through the fused graph: at least one block of them, a torch with oneDNN."""
    return type(act) in (nn.ReLU, nn.LeakyReLU) and num_rows >= BLOCK_ROWS and torch.backends.mkldnn.is_available()


def row_blocks(x, pillar_index):
    """``(rows, pillar_index)`` slices of :data:`BLOCK_ROWS` rows of ``x`` (N, C_in), the last of fewer."""
    for start in range(0, x.shape[0], BLOCK_ROWS):
        yield x[start:start + BLOCK_ROWS], pillar_index[start:start + BLOCK_ROWS]


def product_graph(act, cin, cout):
    """The fused graph ``graph(x (BLOCK_ROWS, cin), weight (cout, cin), bias (cout,)) -> act(x @ weight.T
    + bias)`` for a ReLU or LeakyReLU ``act``, built once per slope and shape (all threads)."""
    slope = act.negative_slope if isinstance(act, nn.LeakyReLU) else None
    key = (slope, cin, cout)
    with _LOCK:
        if key not in _GRAPHS:
            fresh = nn.ReLU() if slope is None else nn.LeakyReLU(slope)   # not in place: fusable
            example = (torch.zeros(BLOCK_ROWS, cin), torch.zeros(cout, cin), torch.zeros(cout))
            _GRAPHS[key] = frozen_trace(_Product(fresh).eval(), example, fuse=True, name='PFN product')
        return _GRAPHS[key]


def product_max(act, blocks, weight, bias, num_pillars):
    """Per pillar the max of ``act(x @ weight.T + bias)`` over its rows: (num_pillars, C), 0 for a
    pillar without rows. ``blocks``: ``(x (n, C_in), pillar_index (n,))`` float32 CPU tensors of
    :data:`BLOCK_ROWS` rows each but the last (:func:`row_blocks`, or
    :meth:`pcdet_sot.inference.point_features.PointRows.blocks`), each used before the next is made."""
    weight, bias = weight.contiguous(), bias.contiguous()   # the layouts the graph was built on
    graph = product_graph(act, weight.shape[1], weight.shape[0])
    running = PillarMax(num_pillars, weight.shape[0])
    for x, pillar_index in blocks:
        running.add(graph(x, weight, bias) if x.shape[0] == BLOCK_ROWS else act(torch.addmm(bias, x, weight.t())),
                    pillar_index)
    return running.result()
