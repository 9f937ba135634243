"""The online tracker's network through ONNX Runtime (``TEST.BACKEND: onnx``).

The graph of :func:`~pcdet_sot.inference.onnx_export.export_onnx` runs one pair per call; a
batch of trackers is run pair by pair. Template features are not cached on this backend (the
graph encodes both branches each call).
"""
import numpy as np
import torch

from .onnx_export import OUTPUT_NAMES, onnx_feeds
from .runner import stage

META_BUDGET = 'pcdet_sot.pillar_budget'


class OnnxRunner:
    """``model``: an ``.onnx`` path or the serialized model bytes. ``num_threads``: ORT intra-op
    threads (default: ORT's choice, all cores). ``spinning``: whether ORT's worker threads
    busy-wait after a run (its default; turn it off when other compute shares the cores, e.g.
    torch in the same process). ``timer``: as for the TorchRunner."""

    def __init__(self, model, num_threads=None, providers=None, spinning=True):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if num_threads:
            options.intra_op_num_threads = int(num_threads)
            options.inter_op_num_threads = 1
        if not spinning:
            options.add_session_config_entry('session.intra_op.allow_spinning', '0')
        source = model if isinstance(model, bytes) else str(model)
        self.session = ort.InferenceSession(source, options, providers=providers or ['CPUExecutionProvider'])
        meta = self.session.get_modelmeta().custom_metadata_map
        if META_BUDGET not in meta:
            raise ValueError(f"{'the ONNX model' if isinstance(model, bytes) else model} has no '{META_BUDGET}' "
                             f"metadata: export it with pcdet_sot.inference.onnx_export.export_onnx")
        self.pillar_budget = int(meta[META_BUDGET])
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        self.voxel_shape = tuple(inputs.get('template_voxels', ()))   # (budget, points per pillar, features)
        self.metadata = dict(meta)
        self.device = torch.device('cpu')
        self.timer = None
        self.batch_threads = None   # track_batch: one chunk (the sessions have their own threads)

    def signature(self):
        return type(self), id(self.session)

    def run(self, sample):
        """One ``prepare_sample`` pair -> ``(box (7,), has_foreground, score)``."""
        feeds = onnx_feeds(sample, self.pillar_budget)
        with stage(self.timer, 'network'):
            boxes, scores, fg = self.session.run(list(OUTPUT_NAMES), feeds)
        return boxes[0], bool(fg[0]), float(scores[0])

    def predict(self, samples, template_keys=None, template_caches=None, collate=None):
        """Same contract as :meth:`pcdet_sot.inference.runner.TorchRunner.predict` (no caching;
        each sample is padded on its own, so ``collate`` is not used)."""
        outs = [self.run(s) for s in samples]
        boxes = np.stack([o[0] for o in outs]).astype(np.float32)
        fg = np.array([o[1] for o in outs], dtype=bool)
        scores = np.array([o[2] for o in outs], dtype=np.float32)
        return boxes, fg, scores, [None] * len(samples)
