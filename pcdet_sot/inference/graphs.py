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

On the CPU (builds of torch with oneDNN; no key: TorchRunner.fuses), the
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

Any module that obeys the batch_dict contract is traced, found by the model's own walk
(:meth:`~pcdet_sot.models.trackers.tracker3d_template.Tracker3DTemplate.steps`) and fed the keys
its ``module_inputs`` names: each grid module of a branch (the backbone) on its maps, the pair
modules (the neck and the head) as one graph on the branches' ``multi_scale_features``, where a
head whose forward is ``finish(batch_dict, network(batch_dict))`` has only its network traced
(the set-prediction head: its decode stays eager), and, with ``SPARSE_VFE`` where the
valid-points PFN does not apply (a VFE that is not of the PillarVFE family), the VFE on its
pillars padded to a power of two (:data:`MIN_PILLARS` at least; always TorchScript, checked
against the eager VFE when built). A module that cannot be traced (the trace raises, or the VFE's
graph disagrees with it) is logged once, by name and with the reason, and runs eager. At most
:data:`MAX_GRAPHS` graphs are kept (least recently used first out): ``track_batch`` with many
different batch sizes traces again rather than holding a copy of the weights per size.
The graphs do not run inside a ``TorchDispatchMode`` such as ``FlopCounterMode``: count the
operations with ``DENSE_ENGINE: eager`` (tools/bench_tracker.py ``eager_modules``).
"""
import logging
import threading
from collections import OrderedDict

import torch

from .tracing import (BatchDictGraph, FusionUnavailable, channels_last_convs, flat_tensors, frozen_trace,
                      rebuild, shapes)

__all__ = ['DenseGraphs', 'FUSION_MIN_BATCH', 'MAX_GRAPHS', 'channels_last_convs', 'frozen_trace']

MAX_GRAPHS = 12
MIN_PILLARS = 256   # the smallest padded pillar count of a VFE graph
FUSION_MIN_BATCH = {'backbone': 2, 'neck_head': 4}   # maps / pairs (tools/bench_fusion.py)
GRAPH_NAMES = {'backbone_2d': 'backbone'}   # a branch module's graph name (FUSION_MIN_BATCH, the graph keys)
TRACE_ERRORS = (RuntimeError, TypeError, KeyError, ValueError, AttributeError, IndexError, NotImplementedError)
_LOGGED = set()   # (graph, module class) already logged as running eager
logger = logging.getLogger(__name__)


class Untraceable(ValueError):
    """A module's graph does not reproduce it."""


def splits(module):
    """Whether ``module``'s forward is ``finish(batch_dict, network(batch_dict))``: only its network is traced."""
    return callable(getattr(module, 'network', None)) and callable(getattr(module, 'finish', None))


def _get(batch_dict, key):
    """``batch_dict[key]`` for a key path ``'template.multi_scale_features'``; a list as a tuple."""
    for part in key.split('.'):
        batch_dict = batch_dict[part]
    return tuple(batch_dict) if isinstance(batch_dict, list) else batch_dict


def _has(batch_dict, key):
    for part in key.split('.'):
        if not isinstance(batch_dict, dict) or part not in batch_dict:
            return False
        batch_dict = batch_dict[part]
    return True


def _pad(tensor, rows):
    out = tensor.new_zeros((rows,) + tuple(tensor.shape[1:]))
    out[:tensor.shape[0]] = tensor
    return out


class DenseGraphs:
    """The traced graphs of one eval-mode ``Tracker3DTemplate``, built on first use per input shape.

    Subclasses change how a graph is built (:meth:`build`) and which inputs share one
    (:meth:`graph_key`): the ONNX Runtime engine (:mod:`pcdet_sot.inference.ort_graphs`) builds
    one graph for most batch sizes. :attr:`eager`: ``{graph name: why its module runs eager}``.
    """

    def __init__(self, model, device, fusion=False):
        self.model, self.device = model, torch.device(device)
        self.fusion = bool(fusion) and self.device.type == 'cpu' and torch.backends.mkldnn.is_available()
        self.graphs = OrderedDict()
        self.layouts = {}   # per graph key: where its flat outputs go (pcdet_sot.inference.tracing.rebuild)
        self.traces = 0   # how many graphs were built (tests, benchmarks)
        self.eager = {}
        self._lock = threading.RLock()   # the chunk threads of BATCH_THREADS share the graphs
        steps = model.steps()
        self.grid_steps = [name for name, _, on_branch in steps if on_branch and name not in model.pillar_modules]
        self.pair_steps = [(name, module) for name, module, on_branch in steps if not on_branch]
        self._wrappers = {}   # the traced wrappers, made once (not per frame)

    @property
    def backbone_applies(self):
        return 'backbone_2d' in self.grid_steps and 'backbone' not in self.eager

    @property
    def pair_applies(self):
        return bool(self.pair_steps) and 'neck_head' not in self.eager

    def branch_graphs(self):
        """``{module name: fn(module, branch) -> branch}``: the grid modules of a branch run by their graphs."""
        return {name: (lambda module, branch, name=name: self.branch_module(name, module, branch))
                for name in self.grid_steps if GRAPH_NAMES.get(name, name) not in self.eager}

    def build(self, key, wrapper, example):
        """A callable ``graph(*example) -> tuple of tensors`` computing ``wrapper(*example)``
        (``key``: :meth:`graph_key` of ``example``), fused when :meth:`fuses` says so."""
        return frozen_trace(channels_last_convs(wrapper).eval(), example, self.fuses(key[0], example), key[0])

    def fuses(self, name, example):
        """Whether the graph ``name`` of ``example`` is built with oneDNN fusion (module docstring)."""
        return self.fusion and name in FUSION_MIN_BATCH and flat_tensors(example)[0].shape[0] >= FUSION_MIN_BATCH[name]

    def graph_key(self, name, example):
        """Inputs with equal keys run the same graph: here, those of equal shapes."""
        return name, shapes(example)

    def _wrapper(self, name, steps, input_keys, network=False):
        key = (name, tuple(input_keys))
        if key not in self._wrappers:
            self._wrappers[key] = BatchDictGraph(steps, input_keys, network).eval()
        return self._wrappers[key]

    def _untraced(self, name, module, reason):
        """Log once that ``module`` (graph ``name``) runs eager, and why; it is not traced again here."""
        self.eager[name] = reason
        if (name, type(module).__qualname__) not in _LOGGED:
            _LOGGED.add((name, type(module).__qualname__))
            logger.warning(f'{type(module).__name__} ({name}) is not traced and runs eager: {reason}')

    def _run(self, name, module, wrapper, example, fixed=False, check=None):
        """The outputs of ``wrapper`` on ``example`` (``{key: value}``) from its graph, built on first
        use per :meth:`graph_key`; None when the module runs eager. ``fixed``: a TorchScript graph per
        shape in every engine; ``check(outputs)``: raises :class:`Untraceable` when a new graph is wrong."""
        if name in self.eager:
            return None
        args = example if isinstance(example, tuple) else (example,)
        own = DenseGraphs if fixed else type(self)
        key = own.graph_key(self, name, example)
        with self._lock:   # the lookup only: the chunk threads of BATCH_THREADS run their graphs at once
            graph = self.graphs.get(key)
            if graph is not None:
                self.graphs.move_to_end(key)
                layout = self.layouts[key]
        if graph is not None:
            return rebuild(layout, graph(*args))
        with self._lock:   # a graph is built by one thread at a time
            if key in self.graphs:   # by another thread, meanwhile
                return rebuild(self.layouts[key], self.graphs[key](*args))
            try:
                wrapper.eager_layout = None
                expected = len(wrapper(*args))   # and its layout: a built graph does not run the Python code
                layout = wrapper.eager_layout = wrapper.layout
                graph = own.build(self, key, wrapper, example)
                outputs = graph(*args)
                if len(outputs) != expected:
                    raise Untraceable(f'its graph returns {len(outputs)} tensors, its forward {expected}')
                result = rebuild(layout, outputs)
                if check is not None:
                    check(result)
            except FusionUnavailable:
                raise
            except TRACE_ERRORS as error:
                self._untraced(name, module, f'{type(error).__name__}: {error}')
                return None
            self.traces += 1
            self.graphs[key], self.layouts[key] = graph, layout
            while len(self.graphs) > MAX_GRAPHS:
                del self.layouts[self.graphs.popitem(last=False)[0]]
            return result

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

    def branch_module(self, step, module, branch):
        """In place of ``module(branch)`` for the grid module ``step`` of the branch modules: its graph
        on the keys of ``model.module_inputs[step]``, its outputs written into ``branch``."""
        name = GRAPH_NAMES.get(step, step)
        keys = self.model.module_inputs.get(step, ())
        missing = [k for k in keys if not _has(branch, k)]
        if not keys or missing:
            self._untraced(name, module, f"the branch lacks its inputs {missing}" if keys else
                           f"{type(self.model).__name__}.module_inputs names no inputs of '{step}'")
            return module(branch)
        example = tuple(_get(branch, k) for k in keys)
        out = self._run(name, module, self._wrapper(name, [(step, module)], keys),
                        example[0] if len(example) == 1 else example)
        if out is None:
            return module(branch)
        branch.update(out)
        return branch

    def backbone(self, module, branch):
        """In place of ``module(branch)`` (the backbone of the model's ``run_branch``)."""
        return self.branch_module('backbone_2d', module, branch)

    def vfe(self, module, branch):
        """In place of ``module(branch)``: the VFE's graph on the branch's pillars padded to a power of
        two (:data:`MIN_PILLARS` at least; padding pillars hold no points), its outputs cut back."""
        keys = self.model.module_inputs.get('vfe', ())
        if not keys or not all(_has(branch, k) for k in keys):
            self._untraced('vfe', module, f'the branch lacks the VFE inputs {list(keys)}')
            return module(branch)
        count = int(branch[keys[0]].shape[0])
        rows = max(MIN_PILLARS, 1 << max(count - 1, 0).bit_length())

        def cut(out):
            return {k: v[:count] if isinstance(v, torch.Tensor) and v.dim() and v.shape[0] == rows else v
                    for k, v in out.items()}

        def check(out):
            eager = module({k: v for k, v in branch.items()})
            for key, value in cut(out).items():
                if not isinstance(value, torch.Tensor):
                    continue
                if value.shape != eager[key].shape or not torch.allclose(value, eager[key], rtol=1e-5, atol=1e-5):
                    diff = (value - eager[key]).abs().max().item() if value.shape == eager[key].shape else 'shape'
                    raise Untraceable(f"its graph on padded pillars gives another '{key}' than its forward "
                                      f"(max difference {diff}): its output depends on the pillar count")

        example = tuple(_pad(branch[k], rows) for k in keys)
        out = self._run('vfe', module, self._wrapper('vfe', [('vfe', module)], keys), example, fixed=True,
                        check=check)
        if out is None:
            return module(branch)
        branch.update(cut(out))
        return branch

    def pair(self, batch_dict):
        """The pair modules (the neck and the head: network, then its eager ``finish``) on the pair batch_dict."""
        *_, (last_name, last) = self.pair_steps
        network = splits(last)
        keys = []
        for name, _ in (self.pair_steps[:-1] if network else self.pair_steps):
            keys += [k for k in self.model.module_inputs.get(name, ()) if _has(batch_dict, k) and k not in keys]
        example = tuple(_get(batch_dict, k) for k in keys)
        out = self._run('neck_head', last, self._wrapper('neck_head', self.pair_steps, keys, network), example)
        if out is None:
            return self.model.run_pair(batch_dict)
        if network:
            return last.finish(batch_dict, out)
        batch_dict.update(out)
        return batch_dict
