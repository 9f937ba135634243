"""``TEST.FAST_PATH.DENSE_ENGINE: auto``: the engine of each dense graph timed on this machine.

Which engine runs a graph fastest depends on the CPU and the shape: docs/benchmarks.md has ONNX
Runtime at 0.56x of TorchScript's time for the paper-size frame on one machine and at 0.93-1.0x
on an AVX2-only AMD EPYC (issue 31), and oneDNN fusion pays from 2 maps / 8 pairs only.
So, in the way of ``cudnn.benchmark``, the first call of each graph and input shape builds it in
every candidate engine (:data:`CANDIDATES`: TorchScript fused where
:data:`~pcdet_sot.inference.graphs.FUSION_MIN_BATCH` says, TorchScript unfused, ONNX Runtime), runs
each :data:`TIMED_RUNS` times interleaved, and keeps the fastest of those whose outputs agree
with the module's own forward within :data:`~pcdet_sot.inference.parity.GRAPH_TOLERANCE`; the
choice is logged once per graph and shape, and the other candidates' graphs of that shape are
dropped. ``mixed`` is the same choice made once, by batch size, from the small configs' tables.
A candidate whose graph cannot be built (no ``onnxruntime``: logged once) is left out; where
none is kept the module runs eager, as in the other engines. CPU only (elsewhere: TorchScript).
"""
import logging
import time

import torch

from .graphs import DenseGraphs
from .parity import GRAPH_TOLERANCE
from .tracing import FusionUnavailable, rebuild, shapes

CANDIDATES = ('torchscript', 'torchscript_unfused', 'onnxruntime')
TIMED_RUNS = 5   # per candidate, interleaved (round-robin), on the first call of a shape
logger = logging.getLogger(__name__)


def _tensors(value):
    """The tensors of a graph's rebuilt outputs (nested dicts / lists / tuples), in order."""
    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, dict):
        return [t for v in value.values() for t in _tensors(v)]
    if isinstance(value, (list, tuple)):
        return [t for v in value for t in _tensors(v)]
    return []


def agree(outputs, expected, tolerance=GRAPH_TOLERANCE):
    """Whether a candidate's tensors equal the eager ones within ``tolerance`` (absolute and relative)."""
    got, want = _tensors(outputs), _tensors(expected)
    return len(got) == len(want) and all(g.shape == w.shape and torch.allclose(g.float(), w.float(), rtol=tolerance,
                                                                               atol=tolerance) for g, w in zip(got, want))


def default_candidates(model, device, fusion=True, flush_denormal=False):
    """``{name: DenseGraphs}`` of :data:`CANDIDATES` (ONNX Runtime only where it is installed: logged)."""
    out = {'torchscript': DenseGraphs(model, device, fusion)}
    if fusion:
        out['torchscript_unfused'] = DenseGraphs(model, device, False)
    try:
        from .ort_graphs import OrtDenseGraphs
        out['onnxruntime'] = OrtDenseGraphs(model, device, flush_denormal=flush_denormal)
    except ImportError as error:
        logger.warning(f'DENSE_ENGINE auto: ONNX Runtime is not a candidate ({error})')
    return out


class AutoDenseGraphs(DenseGraphs):
    """:class:`DenseGraphs` whose every graph and shape runs in the fastest candidate that agrees
    with eager (module docstring). ``candidates``: ``{name: DenseGraphs}`` (tests pass their own)."""

    engine = 'auto'

    def __init__(self, model, device, fusion=True, flush_denormal=False, candidates=None):
        super().__init__(model, device, fusion)
        if self.device.type != 'cpu':
            raise ValueError(f'TEST.FAST_PATH.DENSE_ENGINE auto times CPU engines, the runner device is {device}; '
                             f'use DENSE_ENGINE torchscript there')
        self.candidates = candidates if candidates is not None else \
            default_candidates(model, device, self.fusion, flush_denormal)
        self.choice = {}   # (graph name, input shapes) -> candidate name

    def _run(self, name, module, wrapper, example, fixed=False, check=None):
        if fixed:   # the VFE's graph on padded pillars: TorchScript in every engine
            return super()._run(name, module, wrapper, example, fixed, check)
        key = (name, shapes(example))
        with self._lock:
            if key not in self.choice:
                self.choice[key] = self._choose(key, name, module, wrapper, example)
            chosen = self.choice[key]
        if chosen is None:
            return None
        return self.candidates[chosen]._run(name, module, wrapper, example)

    def _choose(self, key, name, module, wrapper, example):
        """The fastest candidate of ``key`` that agrees with eager (None: none does; the module runs eager)."""
        args = example if isinstance(example, tuple) else (example,)
        with torch.inference_mode():
            wrapper.eager_layout = None
            flat = wrapper(*args)
            expected = rebuild(wrapper.layout, flat)   # as a graph's outputs are rebuilt (a tensor may sit twice)
        timings, rejected = {}, []
        for cand_name, cand in self.candidates.items():   # built, and checked once
            try:
                outputs = cand._run(name, module, wrapper, example)
            except FusionUnavailable:   # this torch build does not fuse it: named in the log line below
                outputs = None
            if outputs is None or not agree(outputs, expected):
                rejected.append(cand_name)
            else:
                timings[cand_name] = []
        for _ in range(TIMED_RUNS):
            for cand_name in timings:
                start = time.perf_counter()
                self.candidates[cand_name]._run(name, module, wrapper, example)
                timings[cand_name].append(time.perf_counter() - start)
        medians = {c: sorted(t)[len(t) // 2] for c, t in timings.items()}
        best = min(medians, key=medians.get) if medians else None
        for cand_name, cand in self.candidates.items():   # only the chosen one keeps a graph of this shape
            if cand_name != best:
                cand.graphs.pop(cand.graph_key(name, example), None)
                cand.layouts.pop(cand.graph_key(name, example), None)
        times = ', '.join(f'{c} {1e3 * t:.2f} ms' for c, t in sorted(medians.items(), key=lambda item: item[1]))
        off = f'; outside the parity bound or not built: {", ".join(rejected)}' if rejected else ''
        logger.info(f'DENSE_ENGINE auto: the {name} graph of {key[1]} runs in {best or "eager"} ({times}{off})')
        if best is None:
            self._untraced(name, module, f'no candidate engine agrees with its forward ({", ".join(rejected)})')
        return best
