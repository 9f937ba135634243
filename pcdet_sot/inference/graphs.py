"""TorchScript graphs of the dense part of a tracker network (``TEST.FAST_PATH.DENSE_ENGINE: torchscript``).

After the scatter, every shape of PillarTrack / SMAT is fixed by the grid and the batch size,
and the small models' time is mostly the per-operation cost of eager PyTorch (hundreds of
small ops per frame, docs/benchmarks.md). So the backbone (per stacked batch) and the neck with
the head's network (per pair batch) are traced once per input shape and frozen
(``torch.jit.freeze``: weights become constants, constant work folded). Outputs equal the eager
modules' up to float rounding, within the fast-path bound of tests/test_inference_fast_path.py;
``torch.jit.optimize_for_inference`` on top (oneDNN weight prepacking) made the backbone faster
but moved headings past that bound on random weights, and made the neck + head slower, so it
is not used (torch.compile, which torch 2.13 points to instead, took minutes to build). The VFE
and the scatter, whose shapes follow the point count, and the head's decode stay eager.

With ``TEST.FAST_PATH.ONEDNN_FUSION`` (on by default; CPU builds of torch with oneDNN), the
graphs of a batch from :data:`FUSION_MIN_BATCH` on are built with oneDNN Graph fusion
(``torch.jit.enable_onednn_fusion``, set only while such a graph is traced and run its first
times, under this module's lock): its Linear layers then run as oneDNN matrix products with
the following GELU, ReLU or residual add fused in, instead of an MKL product (which ran fp32 at
less than half oneDNN's rate on the AMD machine of docs/benchmarks.md), a pass for the
activation and one for the add. The neck and head of one pair ran slower fused inside a
tracker (tools/bench_fusion.py), and torch 2.13's fusion of the backbone's graph of one map
corrupted the heap, so those stay unfused; a graph that was to be fused and is not raises
(:func:`frozen_trace`). Values agree with the unfused graph's to float rounding (the fast-path
bound), and, as without fusion, a batch's rounding can differ from that of the same sample in
another batch size.

``TEST.FAST_PATH.DENSE_ENGINE`` picks the engine: ``torchscript`` (this module), ``onnxruntime``
(:mod:`pcdet_sot.inference.ort_graphs`: the same wrappers exported to ONNX and run by ONNX
Runtime, whose per-operation cost on these small maps is lower), ``mixed`` (ONNX Runtime for the
graphs of one tracker's frame, this module's for the larger batches of ``track_batch``, where
oneDNN's fused products win) or ``eager`` (no graphs).

Only the built-in classes are traced (:class:`PVTv2Siamese`, :class:`CrossFPN` followed by
:class:`SetPredictionHead`); other registered modules run eagerly. At most
:data:`MAX_GRAPHS` graphs are kept (least recently used first out): ``track_batch`` with many
different batch sizes traces again rather than holding a copy of the weights per size.
The graphs do not run inside a ``TorchDispatchMode`` such as ``FlopCounterMode``: count the
operations with ``DENSE_ENGINE: eager`` (tools/bench_tracker.py ``eager_modules``).
"""
import contextlib
import copy
import itertools
import threading
import warnings
from collections import OrderedDict

import torch
import torch.nn as nn

from ..models.backbones_2d.pvt_v2 import PVTv2Siamese
from ..models.heads.set_prediction_head import SetPredictionHead
from ..models.necks.cross_fpn import CrossFPN

MAX_GRAPHS = 12
FUSION_MIN_BATCH = {'backbone': 2, 'neck_head': 4}   # maps / pairs (tools/bench_fusion.py)
FUSION_WARMUP_RUNS = 3   # TorchScript's profiling executor optimizes (and fuses) a graph on its second run
_FUSION_SWITCH = threading.Lock()   # torch's fusion switch is global: one graph built at a time
_TRACE_LOCK = threading.RLock()     # quiet_trace: the warnings filters are process-wide
HEAD_KEYS = ('enc_coords', 'enc_logits', 'dec_coords', 'dec_logits', 'proposal_index')


class _Backbone(nn.Module):
    def __init__(self, backbone):
        super().__init__()
        self.backbone = backbone

    def forward(self, spatial_features):
        return tuple(self.backbone({'spatial_features': spatial_features})['multi_scale_features'])


class _NeckHead(nn.Module):
    def __init__(self, neck, head):
        super().__init__()
        self.neck, self.head = neck, head

    def forward(self, template_feats, search_feats):
        out = self.network(template_feats, search_feats)
        return tuple(out[key] for key in HEAD_KEYS)

    def network(self, template_feats, search_feats):
        fused = self.neck({'template': {'multi_scale_features': list(template_feats)},
                           'search': {'multi_scale_features': list(search_feats)}})['fused_features']
        return self.head.forward_network(fused)


def channels_last_convs(module):
    """A copy of ``module`` that shares every parameter and buffer but the ``nn.Conv2d`` weights,
    which it holds in channels-last memory (same values). The maps between tokens and convs are
    channels-last views ((B, N, C) tokens as (B, C, H, W)); a conv whose weight is laid out
    otherwise converts the weight on every call (oneDNN), and a frozen graph keeps that per-call
    copy. ``module`` itself is left as it is."""
    conv_weights = {id(m.weight) for m in module.modules() if isinstance(m, nn.Conv2d)}
    shared = {id(t): t for t in itertools.chain(module.parameters(), module.buffers()) if id(t) not in conv_weights}
    clone = copy.deepcopy(module, shared)
    for conv in clone.modules():
        if isinstance(conv, nn.Conv2d):
            conv.weight = nn.Parameter(conv.weight.detach().contiguous(memory_format=torch.channels_last),
                                       requires_grad=False)
    return clone


def _shapes(example, batch=True):
    """The shapes and dtypes of a tensor or nested tuples of them (``batch`` False: without dim 0)."""
    if isinstance(example, (tuple, list)):
        return tuple(_shapes(e, batch) for e in example)
    return tuple(example.shape[0 if batch else 1:]), example.dtype


@contextlib.contextmanager
def quiet_trace():
    """Trace or export a fixed-shape graph without its expected warnings (the tracer's
    TracerWarning on shape-derived Python values, the exporters' DeprecationWarning), one trace at
    a time in the process: ``warnings.catch_warnings`` sets and restores the process-wide filters,
    so two threads' traces (the chunk threads of BATCH_THREADS: a PFN product and an ONNX Runtime
    graph) restored each other's and a trace ran on unfiltered warnings. Every tracing site of
    pcdet_sot.inference goes through it (:func:`frozen_trace`, the ONNX Runtime graphs, the ONNX export)."""
    with _TRACE_LOCK, warnings.catch_warnings():
        warnings.simplefilter('ignore', torch.jit.TracerWarning)
        warnings.simplefilter('ignore', DeprecationWarning)   # torch 2.13 points to torch.compile: see the module docstring
        yield


def frozen_trace(module, example, fuse=False, name='graph'):
    """``module`` traced on ``example``, frozen and run until TorchScript has optimized it, with
    torch's oneDNN fusion switch set to ``fuse`` meanwhile and then put back. The switch is global
    and TorchScript reads it when it optimizes a graph (on its second run), so the runs happen
    here, one graph at a time: an unfused graph is not fused by a fused build on another thread.
    ``fuse``: raise unless the optimized graph holds oneDNN fusion groups."""
    args = example if isinstance(example, tuple) else (example,)
    with _FUSION_SWITCH, quiet_trace():
        previous = torch.jit.onednn_fusion_enabled()
        torch.jit.enable_onednn_fusion(fuse)
        try:
            graph = torch.jit.freeze(torch.jit.trace(module, example, check_trace=False))
            with torch.no_grad():
                for _ in range(FUSION_WARMUP_RUNS):
                    graph(*args)
            fused = fuse and 'prim::oneDNNFusionGroup' in str(torch.jit.last_executed_optimized_graph())   # per thread
        finally:
            torch.jit.enable_onednn_fusion(previous)
    if fuse and not fused:
        raise RuntimeError(f'TEST.FAST_PATH.ONEDNN_FUSION: the {name} graph of {_shapes(example)} ran without '
                           f'oneDNN fusion groups (this torch build does not fuse it); set ONEDNN_FUSION: False')
    return graph


def flat_tensors(example):
    """The tensors of nested tuples / lists, in order."""
    if isinstance(example, (tuple, list)):
        return [t for e in example for t in flat_tensors(e)]
    return [example]


class DenseGraphs:
    """The traced graphs of one eval-mode model, built on first use per input shape.

    Subclasses change how a graph is built (:meth:`build`) and which inputs share one
    (:meth:`graph_key`): the ONNX Runtime engine (:mod:`pcdet_sot.inference.ort_graphs`) builds
    one graph for most batch sizes.
    """

    def __init__(self, model, device, fusion=False):
        self.model, self.device = model, torch.device(device)
        self.fusion = bool(fusion) and self.device.type == 'cpu' and torch.backends.mkldnn.is_available()
        self.graphs = OrderedDict()
        self.grid_hw = {}
        self.traces = 0   # how many graphs were built (tests, benchmarks)
        self._lock = threading.RLock()   # the chunk threads of BATCH_THREADS share the graphs
        self.backbone_applies = isinstance(getattr(model, 'backbone_2d', None), PVTv2Siamese)
        self.pair_applies = (isinstance(getattr(model, 'neck', None), CrossFPN)
                             and isinstance(getattr(model, 'head', None), SetPredictionHead)
                             and [n for n in model.module_topology if n not in model.branch_modules] == ['neck', 'head'])
        # the traced wrappers, made once (not per frame)
        self._backbone = _Backbone(model.backbone_2d) if self.backbone_applies else None
        self._neck_head = _NeckHead(model.neck, model.head) if self.pair_applies else None

    def build(self, key, wrapper, example):
        """A callable ``graph(*example) -> tuple of tensors`` computing ``wrapper(*example)``
        (``key``: :meth:`graph_key` of ``example``), fused when :meth:`fuses` says so."""
        return frozen_trace(channels_last_convs(wrapper).eval(), example, self.fuses(key[0], example), key[0])

    def fuses(self, name, example):
        """Whether the graph ``name`` of ``example`` is built with oneDNN fusion (module docstring)."""
        return self.fusion and name in FUSION_MIN_BATCH and flat_tensors(example)[0].shape[0] >= FUSION_MIN_BATCH[name]

    def graph_key(self, name, example):
        """Inputs with equal keys run the same graph: here, those of equal shapes."""
        return name, _shapes(example)

    def _graph(self, name, wrapper, example):
        key = self.graph_key(name, example)
        with self._lock:
            if key in self.graphs:
                self.graphs.move_to_end(key)
                return self.graphs[key]
            graph = self.build(key, wrapper, example)
            self.traces += 1
            self.graphs[key] = graph
            while len(self.graphs) > MAX_GRAPHS:
                self.graphs.popitem(last=False)
            return graph

    def prepare(self, batch_sizes=(1,)):
        """Build the graphs a ``track_batch`` of each size needs (the backbone on 2B and on B maps,
        the neck + head on B pairs) now, on zero maps, rather than in the first frames; only for a
        PointPillarScatter-like ``map_to_bev`` (``num_bev_features``, ``ny``, ``nx``)."""
        scatter = getattr(self.model, 'map_to_bev', None)
        if not (self.backbone_applies and all(hasattr(scatter, a) for a in ('num_bev_features', 'ny', 'nx'))):
            return
        with torch.inference_mode():
            for size in batch_sizes:
                for maps in (2 * size, size):
                    x = torch.zeros(maps, scatter.num_bev_features, scatter.ny, scatter.nx, device=self.device)
                    feats = self.backbone(self.model.backbone_2d, {'spatial_features': x})['multi_scale_features']
                if self.pair_applies:
                    self.pair({'template': {'multi_scale_features': feats}, 'search': {'multi_scale_features': feats},
                               'template_size': torch.ones(size, 3, device=self.device)})

    def backbone(self, module, branch):
        """In place of ``module(branch)`` (the backbone of run_branch_modules)."""
        x = branch['spatial_features']
        feats = list(self._graph('backbone', self._backbone, x)(x))
        branch['multi_scale_features'] = feats
        branch['spatial_features_2d'] = feats[module.output_level]
        return branch

    def pair(self, batch_dict):
        """The neck and the head (network and decode) on the pair batch_dict."""
        t_feats = tuple(batch_dict['template']['multi_scale_features'])
        s_feats = tuple(batch_dict['search']['multi_scale_features'])
        key = ('grid_hw', _shapes((t_feats, s_feats), batch=False))
        with self._lock:
            if key not in self.grid_hw:   # a python tuple of the head's output, not part of a traced graph
                self.grid_hw[key] = self._neck_head.network(t_feats, s_feats)['grid_hw']
        out = dict(zip(HEAD_KEYS, self._graph('neck_head', self._neck_head, (t_feats, s_feats))(t_feats, s_feats)))
        out['grid_hw'] = self.grid_hw[key]
        batch_dict['head_outputs'] = out
        batch_dict.update(self.model.head.decode(out, batch_dict['template_size']))
        return batch_dict


DENSE_ENGINES = ('torchscript', 'onnxruntime', 'mixed', 'eager')   # TEST.FAST_PATH.DENSE_ENGINE


def dense_graphs(engine, model, device, fusion=False, flush_denormal=False):
    """The :class:`DenseGraphs` of ``engine`` (one of :data:`DENSE_ENGINES` but ``eager``);
    ``fusion``: oneDNN fusion of the TorchScript graphs (module docstring); ``flush_denormal``:
    ONNX Runtime's threads flush denormal floats too. ``mixed`` picks an engine per batch size on
    the CPU; on another device (a GPU) its graphs are all TorchScript, as ONNX Runtime's run on the CPU."""
    if engine == 'torchscript' or (engine == 'mixed' and torch.device(device).type != 'cpu'):
        return DenseGraphs(model, device, fusion)
    if engine in ('onnxruntime', 'mixed'):
        from .ort_graphs import MixedDenseGraphs, OrtDenseGraphs
        if engine == 'mixed':
            return MixedDenseGraphs(model, device, fusion, flush_denormal)
        return OrtDenseGraphs(model, device, flush_denormal=flush_denormal)
    builders = [e for e in DENSE_ENGINES if e != 'eager']
    raise ValueError(f"TEST.FAST_PATH.DENSE_ENGINE {engine!r} builds no graphs; valid: {', '.join(builders)}")
