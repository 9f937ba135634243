"""Tracing a batch_dict module: the wrapper that the fast-path graphs and the PFN product trace,
and the tracer's process-wide settings.

:class:`BatchDictGraph` runs modules that obey the batch_dict contract (docs/architecture.md)
on a dict built from tensors, so that ``torch.jit.trace`` and ``torch.onnx.export`` can take
them: ``forward(*inputs)`` returns the tensors that the last module wrote, flat, and
:attr:`BatchDictGraph.layout` puts a graph's flat outputs back into that module's nested
dicts and lists (python values of the outputs, such as a grid's height and width, are kept as
the constants they were for that input shape).
"""
import contextlib
import copy
import itertools
import threading
import warnings

import torch
import torch.nn as nn

FUSION_WARMUP_RUNS = 3   # TorchScript's profiling executor optimizes (and fuses) a graph on its second run
_FUSION_SWITCH = threading.Lock()   # torch's fusion switch is global: one graph built at a time
_TRACE_LOCK = threading.RLock()     # quiet_trace: the warnings filters are process-wide


class FusionUnavailable(RuntimeError):
    """A graph that was to be built with oneDNN fusion ran without fusion groups."""


def shapes(example, batch=True):
    """The shapes and dtypes of a tensor or nested tuples of them (``batch`` False: without dim 0)."""
    if isinstance(example, (tuple, list)):
        return tuple(shapes(e, batch) for e in example)
    return tuple(example.shape[0 if batch else 1:]), example.dtype


def flat_tensors(example):
    """The tensors of nested tuples / lists, in order."""
    if isinstance(example, (tuple, list)):
        return [t for e in example for t in flat_tensors(e)]
    return [example]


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
        warnings.simplefilter('ignore', DeprecationWarning)   # torch 2.13 points to torch.compile (graphs.py)
        yield


def frozen_trace(module, example, fuse=False, name='graph'):
    """``module`` traced on ``example``, frozen and run until TorchScript has optimized it, with
    torch's oneDNN fusion switch set to ``fuse`` meanwhile and then put back. The switch is global
    and TorchScript reads it when it optimizes a graph (on its second run), so the runs happen
    here, one graph at a time: an unfused graph is not fused by a fused build on another thread.
    ``fuse``: raise :class:`FusionUnavailable` unless the optimized graph holds oneDNN fusion groups."""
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
        raise FusionUnavailable(f'oneDNN fusion: the {name} graph of {shapes(example)} ran without oneDNN fusion '
                                f'groups (this torch build does not fuse it); set TEST.FAST_PATH.DENSE_ENGINE '
                                f'onnxruntime or eager (no oneDNN fusion)')
    return graph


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


def _flatten(value, tensors, seen, hint=None):
    """``value``'s layout, its tensors appended to ``tensors`` (one slot per tensor object).
    ``hint``: the layout of an eager run; what was a constant there stays one (a tracer hands
    shape-derived Python numbers, such as a grid's height, on as tensors)."""
    if hint is not None and hint[0] == 'constant':
        return hint
    if isinstance(value, torch.Tensor):
        if id(value) not in seen:
            seen[id(value)] = len(tensors)
            tensors.append(value)
        return ('tensor', seen[id(value)])
    if isinstance(value, dict):
        hints = dict(hint[1]) if hint is not None else {}
        return ('dict', tuple((k, _flatten(v, tensors, seen, hints.get(k))) for k, v in value.items()))
    if isinstance(value, (list, tuple)) and any(isinstance(v, (torch.Tensor, dict, list, tuple)) for v in value):
        hints = hint[1] if hint is not None else [None] * len(value)
        return (type(value).__name__, tuple(_flatten(v, tensors, seen, h) for v, h in zip(value, hints)))
    return ('constant', value)


def rebuild(layout, tensors):
    """The nested value that ``layout`` (:func:`_flatten`'s) describes, with a graph's ``tensors``."""
    kind, body = layout
    if kind == 'tensor':
        return tensors[body]
    if kind == 'dict':
        return {k: rebuild(v, tensors) for k, v in body}
    if kind in ('list', 'tuple'):
        items = [rebuild(v, tensors) for v in body]
        return items if kind == 'list' else tuple(items)
    return body


def _put(batch_dict, key, value):
    """``batch_dict[key] = value`` for a key path ``'template.multi_scale_features'``."""
    *parents, last = key.split('.')
    for part in parents:
        batch_dict = batch_dict.setdefault(part, {})
    batch_dict[last] = list(value) if isinstance(value, tuple) else value


def written(before, after):
    """The entries of ``after`` that a module wrote into the dict that held ``before`` (``{key: id}``)."""
    return {k: v for k, v in after.items() if before.get(k) != id(v)}


class BatchDictGraph(nn.Module):
    """``steps`` (``(name, module)``, run in order on one batch_dict) as a module of tensors.

    ``forward(*inputs)``: the dict ``{input_keys[i]: inputs[i]}`` (a key path such as
    ``'template.multi_scale_features'``; a tuple input becomes a list) through the steps; returns
    the tensors that the last step wrote, one per tensor object, and sets :attr:`layout`, with
    which :func:`rebuild` makes them that step's outputs again (``{key: value}``); set
    :attr:`eager_layout` to an eager run's layout before tracing (:func:`_flatten`). ``network``:
    the last step runs as ``module.network(batch_dict)`` (a module whose forward is
    ``finish(batch_dict, network(batch_dict))``: only its network is traced) and what it returns
    is the output.
    """

    def __init__(self, steps, input_keys, network=False):
        super().__init__()
        self.names = [name for name, _ in steps]
        self.steps = nn.ModuleList([module for _, module in steps])
        self.input_keys, self.network = tuple(input_keys), network
        self.layout = self.eager_layout = None

    def forward(self, *inputs):
        batch_dict = {}
        for key, value in zip(self.input_keys, inputs):
            _put(batch_dict, key, value)
        *first, last = self.steps
        for module in first:
            batch_dict = module(batch_dict)
        if self.network:
            out = last.network(batch_dict)
        else:
            before = {k: id(v) for k, v in batch_dict.items()}
            out = written(before, last(batch_dict))
        tensors = []
        self.layout = _flatten(out, tensors, {}, self.eager_layout)
        return tuple(tensors)
