"""The inference fast path's settings (:class:`FastPathOptions`), ``TEST.FAST_PATH`` of a model
config (all keys optional; ``FAST_PATH: False`` turns every step off: the model's modules run
one by one as in its ``forward``); :mod:`pcdet_sot.inference.runner`
carries them out:

===================== ======= =================================================================
key                   default what it does
===================== ======= =================================================================
SPARSE_VFE            True    the PFN on the valid points only, not on every padded slot
                              (:func:`pcdet_sot.inference.pfn.pfn_valid_points`; equal up to
                              float rounding, the tolerance tests/test_inference_fast_path.py holds);
                              on the CPU its input rows come from one numba pass
                              (:mod:`pcdet_sot.inference.point_features`, bit-equal but for the
                              distance column) for the VFEs that module names;
                              a VFE outside the PillarVFE family (a plug-in) runs instead as a
                              TorchScript graph on pillars padded to a power of two, checked
                              against its forward when built (:mod:`pcdet_sot.inference.graphs`;
                              eager, logged once, where it cannot be traced)
CACHE_TEMPLATE        True    keep a tracker's template features while its template is unchanged
                              (template mode ``first``: computed once per tracklet; see
                              :meth:`pcdet_sot.tracking.online_tracker.OnlineTracker.template_key`)
                              (exact)
PRECISION             fp32    the precision of the neck and the head, and with it of the dense modules:
                              ``fp32``; ``bf16``: ``torch.autocast`` to bfloat16 of the neck and the
                              head (:data:`BF16_MODULES`; the backbone's convolutions are left out:
                              slower in bf16 without AMX) (approximate); ``int8``: int8 dynamic
                              quantization of the ``nn.Linear`` layers of the backbone, the neck and
                              the head (:data:`INT8_MODULES`), on a copy of the model made once per
                              runner (:mod:`pcdet_sot.inference.quantize`; CPU only; approximate).
                              The CPU is checked when the runner is built
                              (:mod:`pcdet_sot.utils.cpu_features`): ``bf16`` without AVX512-BF16 or
                              AMX is refused (emulated there, about 10x slower than fp32); ``int8``
                              without AVX2 is refused (no int8 dot products for fbgemm), without VNNI
                              it runs with a warning (slower than fp32 graphs on the small configs,
                              faster on the paper-size ones); not ``fp32``: no dense graphs (eager)
STACK_BRANCHES        True    the template and search branches (same grid) through the branch
                              modules as one batch of 2B maps, not two calls of B: half the
                              per-call cost of the many small ops (equal up to float rounding;
                              the pair modules then get only ``multi_scale_features`` of each
                              branch, as with a cached template)
DENSE_ENGINE          (below) the backbone and the neck + head network as graphs, built per input
                              shape (:mod:`pcdet_sot.inference.graphs`; equal up to float rounding):
                              ``mixed`` (every shipped config sets it: ONNX Runtime for one
                              tracker's frame, whose lower per-operation cost is the fastest at
                              batch 1 for the small and the paper-size configs on both CPUs
                              measured, TorchScript, oneDNN-fused, for the larger batches of
                              ``track_batch``; on a GPU all TorchScript; needs the ``onnx`` extra),
                              ``torchscript`` (the class default, for configs without the key:
                              traced and frozen), ``onnxruntime`` (exported and run by ONNX
                              Runtime at every batch size, CPU only) or ``eager`` (no graphs);
                              graphs only with PRECISION fp32, else eager
BATCH_THREADS         0       a ``predict`` or ``track_batch`` of 2 or more samples split into at
                              most that many chunks run at once, each on its own thread with one
                              torch intra-op thread
                              (:mod:`pcdet_sot.inference.batch_threads`; the same results);
                              0: torch's thread count when the runner is built, on the CPU
                              (1 elsewhere); 1: off
===================== ======= =================================================================

Every runner calls the network under ``torch.inference_mode`` (exact; no key: bench_tracker
measured 1.03-1.09x over ``torch.no_grad`` at 1 thread). A CPU runner also, with no key:

* builds its TorchScript graphs of 2 or more maps (backbone) / 4 or more pairs (neck + head) with
  oneDNN Graph fusion: their Linear layers as oneDNN products with the activation or residual add
  fused in (:mod:`pcdet_sot.inference.graphs`), and runs the last PFN layer of 8192 or more points
  as such a product in blocks (:mod:`pcdet_sot.inference.pfn_product`); CPU builds with oneDNN;
  equal up to float rounding (docs/benchmarks.md, oneDNN fusion per graph: 0.59-0.72x of the
  unfused backbone from 2 maps, 0.87x-0.62x of the neck + head from 8 pairs, 0.45x of the PFN
  product; many objects per scan: today 1.22-1.48x over unfused from 8 objects);

* flushes denormal floats to zero (``torch.set_flush_denormal(True)``, process-wide, and in its
  worker threads and ONNX Runtime sessions): denormals, which weights and activations of some
  checkpoints produce, make each CPU operation on them many times slower (docs/benchmarks.md,
  slow spells, where the shipped checkpoints' medians are within 10 % off and on);
* keeps freed memory in malloc's heap (:func:`pcdet_sot.utils.heap.keep_freed_memory`,
  process-wide, glibc only): large tensors come from the heap, not from fresh pages that fault on
  first write (no measurement of its own; the process keeps its peak memory).

Under PRECISION bf16 and int8 the head's box arithmetic stays fp32 (its output layers and the decode,
:meth:`pcdet_sot.models.heads.SetPredictionHead.fp32_output_layers`).
"""
from dataclasses import dataclass, fields

from ..config_schema import REPLACED_KEYS, OneOf

DENSE_ENGINES = ('torchscript', 'onnxruntime', 'mixed', 'eager')   # TEST.FAST_PATH.DENSE_ENGINE (runner.dense_graphs)
PRECISIONS = ('fp32', 'bf16', 'int8')   # TEST.FAST_PATH.PRECISION
BF16_MODULES = ('neck', 'head')   # the modules PRECISION bf16 autocasts
INT8_MODULES = ('backbone_2d', 'neck', 'head')   # those whose Linear layers PRECISION int8 quantizes


@dataclass(frozen=True)
class FastPathOptions:
    sparse_vfe: bool = True
    cache_template: bool = True
    precision: str = 'fp32'
    stack_branches: bool = True
    dense_engine: str = 'torchscript'
    batch_threads: int = 0

    def __post_init__(self):
        if isinstance(self.batch_threads, bool) or not isinstance(self.batch_threads, int) or self.batch_threads < 0:
            raise ValueError(f'TEST.FAST_PATH.BATCH_THREADS must be an integer >= 0 (0: as many as torch uses), '
                             f'got {self.batch_threads!r}')
        if self.dense_engine not in DENSE_ENGINES:
            raise ValueError(f"TEST.FAST_PATH.DENSE_ENGINE {self.dense_engine!r} is not an engine; valid: "
                             f"{', '.join(DENSE_ENGINES)}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"TEST.FAST_PATH.PRECISION {self.precision!r} is not a precision; valid: "
                             f"{', '.join(PRECISIONS)}")

    @property
    def bf16(self):
        return self.precision == 'bf16'

    @property
    def int8(self):
        return self.precision == 'int8'

    @classmethod
    def from_config(cls, test_cfg=None):
        """From a config's ``TEST`` section (``TEST.FAST_PATH``: a dict, ``True`` or ``False``)."""
        value = (test_cfg or {}).get('FAST_PATH', True)
        if isinstance(value, bool):
            return cls() if value else cls.reference()
        keys = {f.name.upper(): f.name for f in fields(cls)}
        unknown = sorted(set(value) - set(keys))
        if unknown:
            renamed = ' (TORCHSCRIPT is now DENSE_ENGINE: torchscript, onnxruntime or eager)' \
                if 'TORCHSCRIPT' in unknown else ''
            renamed += ''.join(f' ({k}: {REPLACED_KEYS[f"TEST.FAST_PATH.{k}"]})' for k in unknown
                               if f'TEST.FAST_PATH.{k}' in REPLACED_KEYS)
            raise KeyError(f"unknown TEST.FAST_PATH keys {unknown}{renamed}; valid: {', '.join(keys)}")
        kwargs = {keys[k]: v if k in RAW_KEYS else bool(v) for k, v in value.items()}
        return cls(**kwargs)

    @classmethod
    def reference(cls):
        """Every step off: the model's own modules, one by one."""
        return cls(sparse_vfe=False, cache_template=False, precision='fp32',
                   stack_branches=False, dense_engine='eager', batch_threads=1)


RAW_KEYS = {'PRECISION': OneOf(*PRECISIONS), 'DENSE_ENGINE': str, 'BATCH_THREADS': int}   # the keys that are not bool
FAST_PATH_KEYS = (bool, {f.name.upper(): RAW_KEYS.get(f.name.upper(), bool)
                         for f in fields(FastPathOptions)})  # TEST.FAST_PATH (pcdet_sot.config_schema)
