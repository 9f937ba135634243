"""The dense graphs of :mod:`pcdet_sot.inference.graphs` run by ONNX Runtime
(``TEST.FAST_PATH.DENSE_ENGINE: onnxruntime``; ``mixed``: :class:`MixedDenseGraphs`, ONNX Runtime
for one tracker's frame and TorchScript for the larger batches).

The same wrappers as the TorchScript engine (the backbone on a stack of maps; the neck and the
head's network on a batch of pairs) are exported to ONNX in memory (``torch.onnx``'s
TorchScript exporter, opset :data:`~pcdet_sot.inference.onnx_export.OPSET`) with the batch as a
dynamic axis, so one graph serves every batch size of ``track_batch`` but those of one tracker's
frame (:data:`STATIC_BATCHES`: 1 or 2 maps, 1 pair), which get graphs of fixed shapes (ONNX
Runtime plans those better: 1.5-2 ms less per frame of the small models, docs/benchmarks.md).
A session is built on first use per key, with ``torch.get_num_threads()`` intra-op threads at that moment and
worker threads that sleep between runs (they do not spin against torch's threads or another
process). Inputs and outputs cross as numpy arrays sharing the tensors' memory. The VFE, the
scatter and the head's decode stay eager, as with TorchScript. CPU only.

Unlike ``TEST.BACKEND: onnx`` (:mod:`pcdet_sot.inference.onnx_runner`: the whole network with
a dense VFE, pair by pair), this engine keeps every other fast-path step: the sparse VFE, the
template cache and the stacked branches.
"""
import io

import numpy as np
import torch

from .graphs import DenseGraphs
from .onnx_export import OPSET
from .tracing import flat_tensors, quiet_trace, shapes

STATIC_BATCHES = (1, 2)


def _ort(engine='onnxruntime'):
    try:
        import onnxruntime
    except ImportError as error:
        raise ImportError(f'TEST.FAST_PATH.DENSE_ENGINE {engine} needs the onnxruntime package: '
                          f'pip install -e ".[onnx]", or set TEST.FAST_PATH.DENSE_ENGINE torchscript') from error
    return onnxruntime


def ort_session(model_bytes, threads, ort=None, flush_denormal=False):
    """An ONNX Runtime CPU session of a serialized model, as this engine runs its graphs:
    ``threads`` intra-op threads whose workers sleep between runs, one inter-op thread;
    ``flush_denormal``: those threads flush denormal floats to zero (``torch.set_flush_denormal``
    sets it for the calling thread only)."""
    ort = ort or _ort()
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.add_session_config_entry('session.intra_op.allow_spinning', '0')
    if flush_denormal:
        options.add_session_config_entry('session.set_denormal_as_zero', '1')
    return ort.InferenceSession(model_bytes, options, providers=['CPUExecutionProvider'])


class OrtGraph:
    """One ONNX Runtime session called like a traced graph: ``graph(*tensors) -> tuple of tensors``."""

    def __init__(self, session, input_names):
        self.session = session
        used = {i.name for i in session.get_inputs()}   # the exporter drops inputs the graph never reads
        self.inputs = [(i, name) for i, name in enumerate(input_names) if name in used]
        self.outputs = [o.name for o in session.get_outputs()]

    def __call__(self, *args):
        flat = flat_tensors(args)
        feeds = {name: np.ascontiguousarray(flat[i].detach().numpy()) for i, name in self.inputs}
        return tuple(torch.from_numpy(out) for out in self.session.run(self.outputs, feeds))


class OrtDenseGraphs(DenseGraphs):
    """:class:`DenseGraphs` whose graphs are ONNX Runtime sessions (``fusion``: of the TorchScript
    graphs that :class:`MixedDenseGraphs` builds; ``flush_denormal``: :func:`ort_session`'s)."""

    engine = 'onnxruntime'

    def __init__(self, model, device, fusion=False, flush_denormal=False):
        if torch.device(device).type != 'cpu':
            raise ValueError(f'TEST.FAST_PATH.DENSE_ENGINE {self.engine} runs on the CPU, the runner device is '
                             f'{device}; use DENSE_ENGINE torchscript there')
        self.ort = _ort(self.engine)
        self.flush_denormal = flush_denormal
        super().__init__(model, device, fusion)

    def graph_key(self, name, example):
        """Batches of :data:`STATIC_BATCHES` by shape; other batch sizes share the dynamic graph;
        per torch thread count (a session keeps the count it was built with: BATCH_THREADS'
        chunk threads run one)."""
        batch = flat_tensors(example)[0].shape[0]
        static = batch in STATIC_BATCHES
        return name, batch if static else 'dynamic', shapes(example, batch=static), torch.get_num_threads()

    def build(self, key, wrapper, example):
        dynamic = key[1] == 'dynamic'
        args = example if isinstance(example, tuple) else (example,)
        inputs = [f'input_{i}' for i in range(len(flat_tensors(args)))]
        with torch.inference_mode():
            num_outputs = len(flat_tensors(wrapper(*args)))
        outputs = [f'output_{i}' for i in range(num_outputs)]
        buffer = io.BytesIO()
        # quiet_trace: the exporter's deprecation notice and the tracer's shape-to-int warnings (the
        # map shapes are fixed per graph; the batch axis is dynamic and checked in the tests)
        with torch.no_grad(), quiet_trace():
            torch.onnx.export(wrapper.eval(), args, buffer, input_names=inputs, output_names=outputs,
                              dynamic_axes={n: {0: 'batch'} for n in inputs + outputs} if dynamic else None,
                              opset_version=OPSET,
                              do_constant_folding=True, dynamo=False)
        return OrtGraph(ort_session(buffer.getvalue(), torch.get_num_threads(), self.ort, self.flush_denormal), inputs)


class MixedDenseGraphs(OrtDenseGraphs):
    """``DENSE_ENGINE: mixed``: ONNX Runtime graphs for the batches of :data:`STATIC_BATCHES` (one
    tracker's frame, where ONNX Runtime's lower per-operation cost wins), TorchScript graphs
    (:class:`~pcdet_sot.inference.graphs.DenseGraphs`, oneDNN-fused from
    :data:`~pcdet_sot.inference.graphs.FUSION_MIN_BATCH` on) for the larger batches of
    ``track_batch``, where oneDNN's products win (docs/benchmarks.md, the small-model sections)."""

    engine = 'mixed'

    def _static(self, example):
        return flat_tensors(example)[0].shape[0] in STATIC_BATCHES

    def graph_key(self, name, example):
        return super().graph_key(name, example) if self._static(example) else DenseGraphs.graph_key(self, name, example)

    def build(self, key, wrapper, example):
        return super().build(key, wrapper, example) if self._static(example) else \
            DenseGraphs.build(self, key, wrapper, example)
