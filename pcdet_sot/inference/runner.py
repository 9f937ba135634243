"""How the online tracker runs its network on a batch of samples: the PyTorch runner and its
inference fast path.

The fast-path steps and their ``TEST.FAST_PATH`` keys are listed in :mod:`pcdet_sot.inference.fast_path`.

A runner's :meth:`TorchRunner.predict` takes ``prepare_sample`` dicts and returns numpy boxes,
so the ONNX Runtime runner (:mod:`pcdet_sot.inference.onnx_runner`) can stand in for it.
"""
import contextlib
import functools
import logging
import threading

import numpy as np
import torch

from ..datasets.processor.pair import PairProcessor, load_data_to_device
from ..utils.cpu_features import check_precision
from ..utils.heap import keep_freed_memory
from .batch_threads import BatchThreads
from .fast_path import BF16_MODULES, DENSE_ENGINES, INT8_MODULES, FastPathOptions
from .graphs import DenseGraphs
from .pfn import pfn_points, pfn_streamed, pillar_vfe_family, streams
from .point_features import kernel_applies, pfn_input_rows, valid_point_features
from .quantize import quantize_linear_int8

TEMPLATE_FEATURES = 'multi_scale_features'  # the last branch module's output (docs/architecture.md)
logger = logging.getLogger(__name__)


def sparse_vfe_applies(vfe):
    """The valid-points PFN reproduces ``vfe.forward`` only for the PillarVFE family with padded
    slots masked (not in OpenPCDet's mode, ``MASK_PADDED_SLOTS: False``, where they enter the max)."""
    return pillar_vfe_family(vfe) and vfe.mask_padded_slots


def sparse_vfe_forward(vfe, branch, point_kernel=False, fused_product=False):
    """``vfe(branch)`` in eval mode with the PFN on the valid points only: writes ``pillar_features``
    (M, C). ``point_kernel``: the PFN's input rows from the numba pass of
    :mod:`pcdet_sot.inference.point_features` (CPU; the VFEs of its ``kernel_applies``);
    ``fused_product``: the last PFN layer of many rows as a oneDNN-fused graph
    (:mod:`pcdet_sot.inference.pfn_product`), and then, for a single-layer PFN on rows the pass
    makes whole, those rows made a block at a time (:func:`pcdet_sot.inference.pfn.pfn_streamed`)."""
    num_pillars = branch['voxels'].shape[0]
    final = pfn_input_rows(vfe, branch) if point_kernel else None
    if final is not None and fused_product and streams(vfe.pfn_layers, final[0].count):
        branch['pillar_features'] = pfn_streamed(vfe.pfn_layers, final[0], num_pillars, final[1])
        return branch
    if final is not None:
        features, pillar_index, columns = (*final[0].whole(), final[1])
    elif point_kernel:   # a VFE with its own encoding: the pass's rows through its encode
        features, pillar_index, columns = (*valid_point_features(vfe, branch), None)
    else:
        features, pillar_index, columns = (*vfe.valid_point_features(branch), None)
    branch['pillar_features'] = pfn_points(vfe.pfn_layers, features, pillar_index, num_pillars, columns, fused_product)
    return branch


def stage(around, name):
    """``around(name)``: a context manager entered around the module ``name`` (timing, autocast)."""
    return around(name) if around is not None else contextlib.nullcontext()


def dense_graphs(engine, model, device, fusion=False, flush_denormal=False):
    """The :class:`~pcdet_sot.inference.graphs.DenseGraphs` of ``engine`` (one of
    :data:`~pcdet_sot.inference.fast_path.DENSE_ENGINES` but ``eager``); ``fusion``: oneDNN fusion
    of the TorchScript graphs; ``flush_denormal``: ONNX Runtime's threads flush denormal floats
    too. ``mixed`` picks an engine per batch size on the CPU; on another device (a GPU) its graphs
    are all TorchScript, as ONNX Runtime's run on the CPU."""
    if engine == 'torchscript' or (engine == 'mixed' and torch.device(device).type != 'cpu'):
        return DenseGraphs(model, device, fusion)
    if engine in ('onnxruntime', 'mixed'):
        from .ort_graphs import MixedDenseGraphs, OrtDenseGraphs
        if engine == 'mixed':
            return MixedDenseGraphs(model, device, fusion, flush_denormal)
        return OrtDenseGraphs(model, device, flush_denormal=flush_denormal)
    builders = [e for e in DENSE_ENGINES if e != 'eager']
    raise ValueError(f"TEST.FAST_PATH.DENSE_ENGINE {engine!r} builds no graphs; valid: {', '.join(builders)}")


def float32_tensors(value):
    """``value`` (a batch dict, or nested dicts / lists / tuples of tensors) with its bfloat16
    tensors as float32; dicts are updated in place."""
    if isinstance(value, torch.Tensor):
        return value.float() if value.dtype == torch.bfloat16 else value
    if isinstance(value, dict):
        for key, item in value.items():
            value[key] = float32_tensors(item)
        return value
    if isinstance(value, (list, tuple)):
        return type(value)(float32_tensors(item) for item in value)
    return value


def stack_branch_dicts(branches):
    """Branch dicts (``voxels``, ``voxel_num_points``, ``voxel_coords`` [sample, z, y, x],
    ``batch_size``) as one: their samples numbered on, in order."""
    offsets, total = [], 0
    for b in branches:
        offsets.append(total)
        total += int(b['batch_size'])
    coords = [b['voxel_coords'] + b['voxel_coords'].new_tensor([off, 0, 0, 0]) for b, off in zip(branches, offsets)]
    return dict(voxels=torch.cat([b['voxels'] for b in branches]),
                voxel_num_points=torch.cat([b['voxel_num_points'] for b in branches]),
                voxel_coords=torch.cat(coords), batch_size=total)


class TorchRunner:
    """Runs a tracker network (eval mode) for the online tracker.

    ``model``: a ``Tracker3DTemplate`` (run step by step through its walk, ``run_branch`` /
    ``run_pair``, so that the template branch can be skipped, the sparse VFE and the graphs used), or any module
    mapping a collated batch_dict to ``pred_boxes`` / ``pred_scores`` / ``has_foreground``
    (then only PRECISION applies, to the whole model). ``timer``:
    optional ``timer(stage name)`` context manager, entered around each module call (CPU
    timings: no CUDA synchronisation), ``'network'`` for a whole-model call.

    :attr:`model` is the network run: ``model`` itself, or with PRECISION int8 its int8 copy (made here,
    once; ``model`` keeps its float layers); :attr:`given_model` is always ``model``.

    PRECISION bf16 / int8 on a CPU that would emulate them raise
    :class:`pcdet_sot.utils.cpu_features.EmulatedOnThisCpu`, a ValueError (why, and what it would
    cost); int8 without VNNI logs a warning (:func:`~pcdet_sot.utils.cpu_features.check_precision`);
    ``allow_emulated=True`` (not a config key: for benchmarks that measure that cost) runs them anyway.
    """

    flushes_denormals = True   # process-wide; bench_speed sets it False for its unflushed paths
    fuses = True   # oneDNN fusion of the TorchScript graphs and the PFN product; bench_speed's unfused path: False

    def __init__(self, model, options=None, device=None, allow_emulated=False):
        self.given_model = model.eval()
        self.options = options if options is not None else FastPathOptions()
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        self.stepwise = all(hasattr(model, a) for a in ('steps', 'run_branch', 'run_pair'))
        self._check_modules()
        check_precision(self.device, self.options.precision, logger, allow_emulated)
        self.model = self._int8_copy(model) if self.options.int8 else model
        self.use_sparse_vfe = self.options.sparse_vfe and self.stepwise and sparse_vfe_applies(model.vfe)
        self.uses_point_kernel = self.use_sparse_vfe and self.device.type == 'cpu' and kernel_applies(model.vfe)
        self._vfe_step = functools.partial(sparse_vfe_forward, point_kernel=self.uses_point_kernel,
                                           fused_product=self.fuses)
        self.caches_template = self.options.cache_template and self.stepwise
        self.stacks_branches = self.options.stack_branches and self.stepwise
        graphs = self.options.dense_engine != 'eager' and self.stepwise and self.options.precision == 'fp32'
        flush = self.flushes_denormals and self.device.type == 'cpu'
        self.graphs = dense_graphs(self.options.dense_engine, self.model, self.device, self.fuses, flush) \
            if graphs else None
        if flush:
            torch.set_flush_denormal(True)
        if self.device.type == 'cpu':
            keep_freed_memory()
        threads = self.options.batch_threads or (torch.get_num_threads() if self.device.type == 'cpu' else 1)
        self.batch_threads = BatchThreads(threads, flush) if threads > 1 else None
        self._local = threading.local()

    @property
    def timer(self):
        """The stage timer of the calling thread (None: untimed). The chunk threads of
        BATCH_THREADS run untimed: a chunked :meth:`predict` is one ``batch_threads`` stage of the
        caller's timer, and ``track_batch``'s chunks are not timed."""
        return getattr(self._local, 'timer', None)

    @timer.setter
    def timer(self, value):
        self._local.timer = value

    def _check_modules(self):
        """The modules of PRECISION bf16 and int8 are modules of the model (stepwise models only)."""
        if not self.stepwise:
            return
        for key, on, names in (('PRECISION bf16 (the neck and the head)', self.options.bf16, BF16_MODULES),
                               ('PRECISION int8 (the backbone, the neck and the head)', self.options.int8,
                                INT8_MODULES)):
            unknown = [n for n in names if n not in self.given_model.module_topology]
            if on and unknown:
                raise ValueError(f"TEST.FAST_PATH.{key}: unknown modules {unknown}; the model's modules: "
                                 f"{', '.join(self.given_model.module_topology)}")

    def _int8_copy(self, model):
        if self.device.type != 'cpu':
            raise ValueError(f'TEST.FAST_PATH.PRECISION int8: dynamic int8 quantization runs on the CPU only, the '
                             f'runner device is {self.device}; set TEST.FAST_PATH.PRECISION fp32 or run on the CPU')
        return quantize_linear_int8(model, INT8_MODULES if self.stepwise else None)

    def signature(self):
        """Runners with equal signatures can advance trackers together (``track_batch``): same
        given model, options (PRECISION included) and device."""
        return type(self), id(self.given_model), self.options, self.device

    def _around(self, name):
        """Timer and (for the bf16 modules) autocast around one module call."""
        stack = contextlib.ExitStack()
        if self.timer is not None:
            stack.enter_context(self.timer(name))
        if self._in_bf16(name):
            stack.enter_context(torch.autocast(self.device.type, dtype=torch.bfloat16))
        return stack

    def _in_bf16(self, name):
        """Whether the module ``name`` (``'network'``: the whole model) runs under bf16 autocast."""
        return self.options.bf16 and (name in BF16_MODULES or name == 'network')

    def _after(self, name, batch):
        """A bf16 module hands float32 on: the next module may run outside autocast (fp32, int8)."""
        return float32_tensors(batch) if self._in_bf16(name) else batch

    # -- the network, step by step ------------------------------------------------------------
    def encode_branch(self, branch):
        """The branch modules (VFE, scatter, backbone) on one branch dict: the grid modules by their
        graphs; the VFE by the valid-points PFN (SPARSE_VFE, the PillarVFE family), else by its graph."""
        replace = self.graphs.branch_graphs() if self.graphs is not None else {}
        if self.use_sparse_vfe:
            replace['vfe'] = self._vfe_step
        elif self.options.sparse_vfe and self.graphs is not None and 'vfe' not in self.graphs.eager:
            replace['vfe'] = self.graphs.vfe
        return self.model.run_branch(branch, replace, self._around, self._after)

    def encode_branches(self, branches):
        """The :data:`TEMPLATE_FEATURES` of each branch dict of ``branches``, from one stacked
        call of the branch modules (``STACK_BRANCHES``) or one call each."""
        if len(branches) == 1 or not self.stacks_branches:
            return [self.encode_branch(b)[TEMPLATE_FEATURES] for b in branches]
        feats = self.encode_branch(stack_branch_dicts(branches))[TEMPLATE_FEATURES]
        sizes = [int(b['batch_size']) for b in branches]
        per_level = [f.split(sizes) for f in feats]
        return [[level[i] for level in per_level] for i in range(len(branches))]

    def _encode_pair_branches(self, batch_dict, samples, keys, caches, collate):
        """Encode ``batch_dict['template']`` (only the samples whose template key missed the
        cache, when caching) and ``batch_dict['search']``; returns the cache entries."""
        num = len(samples)
        hits = [self.caches_template and c is not None and k is not None and c[0] == k for k, c in zip(keys, caches)]
        missing = [i for i, hit in enumerate(hits) if not hit]
        if not self.caches_template and not self.stacks_branches:   # every module output kept, as forward()
            batch_dict['template'] = self.encode_branch(batch_dict['template'])
            batch_dict['search'] = self.encode_branch(batch_dict['search'])
            return [None] * num
        template = batch_dict['template'] if len(missing) == num else \
            load_data_to_device(collate([samples[i] for i in missing])['template'], self.device) if missing else None
        encoded = self.encode_branches([template, batch_dict['search']] if template is not None
                                       else [batch_dict['search']])
        template_feats = encoded[0] if template is not None else None
        entries = list(caches) if self.caches_template else [None] * num
        if self.caches_template:
            for row, i in enumerate(missing):
                entries[i] = (keys[i], [f[row:row + 1] for f in template_feats])
            if len(missing) < num:
                template_feats = [torch.cat([e[1][level] for e in entries]) for level in range(len(entries[0][1]))]
        batch_dict['template'] = {TEMPLATE_FEATURES: template_feats, 'batch_size': num}
        batch_dict['search'] = {TEMPLATE_FEATURES: encoded[-1], 'batch_size': num}
        return entries

    # -- the runner API -----------------------------------------------------------------------
    def predict(self, samples, template_keys=None, template_caches=None, collate=None):
        """Run the network on ``samples`` (``prepare_sample`` dicts, one per tracker), collated by
        ``collate`` (default :meth:`PairProcessor.collate_batch`).

        ``template_keys``: per sample a hashable id of its template's content, or None when it
        may not be reused; ``template_caches``: per sample the entry this method returned for
        it last time (None at first). Returns ``(boxes (B, 7), has_foreground (B,) bool,
        scores (B,), caches)``, boxes in the search frame; ``caches``: the new entries (all
        None when template caching is off).
        """
        num = len(samples)
        keys = list(template_keys) if template_keys is not None else [None] * num
        caches = list(template_caches) if template_caches is not None else [None] * num
        collate = collate or PairProcessor.collate_batch
        if self.model.training:   # put back in eval mode after a model.train(); no module walk per call
            self.model.eval()
        if self.batch_threads is None:
            return self._predict_chunk(0, num, samples, keys, caches, collate)
        with stage(self._around, 'batch_threads'):
            parts = self.batch_threads.map(self._predict_chunk, num, samples, keys, caches, collate)
        if len(parts) == 1:
            return parts[0]
        return (*(np.concatenate([part[i] for part in parts]) for i in range(3)),
                [entry for part in parts for entry in part[3]])

    def prepare(self, batch_sizes=(1,)):
        """Build the dense graphs that ``track_batch`` of each size needs now
        (:meth:`~pcdet_sot.inference.graphs.DenseGraphs.prepare`)."""
        if self.graphs is None:
            return
        for size in batch_sizes:
            self.graphs.prepare((size,))

    def _predict_chunk(self, start, stop, samples, keys, caches, collate):
        """:meth:`predict` of ``samples[start:stop]``."""
        samples, keys, caches = samples[start:stop], keys[start:stop], caches[start:stop]
        batch_dict = load_data_to_device(collate(samples), self.device)
        entries = [None] * len(samples)
        with torch.inference_mode():
            if not self.stepwise:
                with self._around('network'):
                    batch_dict = self.model(batch_dict)
            else:
                entries = self._encode_pair_branches(batch_dict, samples, keys, caches, collate)
                if self.graphs is not None and self.graphs.pair_applies:
                    with stage(self._around, 'neck_head'):
                        batch_dict = self.graphs.pair(batch_dict)
                else:
                    batch_dict = self.model.run_pair(batch_dict, around=self._around, after=self._after)
            boxes = batch_dict['pred_boxes'].detach().float().cpu().numpy()
            fg = batch_dict['has_foreground'].detach().cpu().numpy().astype(bool)
            scores = batch_dict['pred_scores'].detach().float().cpu().numpy()
        return boxes, fg, scores, entries

