"""Whether this CPU runs bf16 and int8 natively: the one check behind ``TEST.FAST_PATH.PRECISION``
(:class:`pcdet_sot.inference.runner.TorchRunner` calls :func:`check_precision` when it is built:
it refuses what this CPU would emulate, raising :class:`EmulatedOnThisCpu`, and warns where int8
runs without VNNI) and ``tools/train.py --use_amp`` / ``OPTIMIZATION.USE_AMP`` (bf16
autocast on the CPU: :func:`training_autocast` falls back to fp32 with a logged warning).

- bf16 is native with AVX512-BF16 or AMX (``torch.cpu._is_avx512_bf16_supported()``,
  ``torch.cpu._is_amx_tile_supported()``). Without them oneDNN emulates it: on an AMD EPYC
  with AVX2 only, the paper-size ``pillartrack_car`` took 1471 ms per frame in bf16 against
  144 ms in fp32 (1 thread; issue 31).
- int8 (dynamic quantization of the Linear layers, fbgemm) is native from AVX2 on
  (``torch.cpu._is_avx2_supported()``: its int8 dot products; AVX512-VNNI / AVX-VNNI,
  ``torch.cpu._is_vnni_supported()``, only make them faster). Without VNNI it runs with a
  warning (:data:`INT8_NO_VNNI_COST`): it is not emulated, and on that AVX2 EPYC the paper-size
  model ran in int8 as fast as in fp32 graphs or faster, the small configs 2.2x-3.4x slower: the
  cost depends on the model, not on the CPU alone, so it is not refused.

Only x86 CPUs are checked (the flags are x86 ones; on ARM, int8 runs QNNPACK's NEON kernels), and
only the CPU: a CUDA device is never checked.
"""
import platform

import torch

BF16_COST = ('about 10x slower than fp32 (1471 ms against 144 ms per frame for the paper-size pillartrack_car '
             'on an AVX2-only AMD EPYC, 1 thread; README, Speed and deployment)')
INT8_COST = 'its cost is not measured here; on an AVX2 CPU the paper-size model ran 116.8 ms in int8 against 143.9 ms'
INT8_NO_VNNI_COST = ('on an AVX2-only AMD EPYC (1 thread, interleaved with fp32, random weights) the paper-size '
                     'pillartrack_car ran as fast as fp32 graphs or faster (268 against 277 ms per frame beside '
                     'other jobs; 116.8 against 143.9 ms in issue 31), the small configs 2.2x-3.4x slower '
                     '(pillartrack_small_car 37.1 against 16.6 ms, smat_small_car 66.5 against 19.7 ms): keep fp32 '
                     'there unless int8 measures faster for your model (tools/bench/bench_tracker.py)')


def is_x86():
    return platform.machine().lower() in ('x86_64', 'amd64', 'i386', 'i686')


def cpu_name():
    return torch.cpu.get_capabilities().get('cpu_name') or platform.processor() or 'unknown CPU'


def native_bf16():
    """Whether this CPU has bf16 instructions (AVX512-BF16 or AMX); True off x86 (not checked)."""
    return not is_x86() or torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()


def has_vnni():
    """Whether this CPU has VNNI int8 dot products (AVX512-VNNI / AVX-VNNI); True off x86 (not checked)."""
    return not is_x86() or torch.cpu._is_vnni_supported()


def native_int8():
    """Whether this CPU has int8 dot products for fbgemm (AVX2 or better); True off x86 (not checked)."""
    return not is_x86() or torch.cpu._is_avx2_supported()


def emulated(dtype):
    """Why ``dtype`` (``'bf16'`` or ``'int8'``) would not run natively on this CPU, with its cost;
    None where it does."""
    if dtype == 'bf16':
        return None if native_bf16() else (f'bf16 on this CPU ({cpu_name()}: no AVX512-BF16, no AMX) is emulated, '
                                           f'{BF16_COST}')
    if dtype == 'int8':
        return None if native_int8() else (f'int8 on this CPU ({cpu_name()}: no AVX2) has no int8 dot products for '
                                           f'the quantized Linear layers (fbgemm needs AVX2; VNNI runs them faster); '
                                           f'{INT8_COST}')
    raise ValueError(f"dtype {dtype!r}: the CPU check knows 'bf16' and 'int8'")


class EmulatedOnThisCpu(ValueError):
    """A precision this CPU would emulate (:func:`check_precision`)."""


def check_precision(device, precision, logger, allow_emulated=False, key='TEST.FAST_PATH.PRECISION'):
    """Raise :class:`EmulatedOnThisCpu` when ``precision`` (``fp32``, ``bf16`` or ``int8``) would be
    emulated on this CPU (unless ``allow_emulated``: benchmarks that measure that cost); warn on
    ``logger`` for int8 without VNNI. Nothing on a device other than the CPU."""
    if torch.device(device).type != 'cpu' or precision == 'fp32':
        return
    reason = emulated(precision)
    if reason and not allow_emulated:
        raise EmulatedOnThisCpu(f'{key} {precision}: {reason}; set {key} fp32 (or run on a CPU with native '
                                f'{precision}; TorchRunner(..., allow_emulated=True) runs it anyway, to measure '
                                f'that cost)')
    if precision == 'int8' and not reason and not has_vnni():
        logger.warning(f'{key} int8 on this CPU ({cpu_name()}: AVX2, no VNNI): the int8 products run without VNNI '
                       f'dot products, and the dense modules eager (no graphs); {INT8_NO_VNNI_COST}')


def training_autocast(device, use_amp, logger):
    """Whether training runs under autocast: ``use_amp`` (``--use_amp`` / ``OPTIMIZATION.USE_AMP``)
    unless the device is the CPU and it would emulate bf16 there; then fp32, with a warning on
    ``logger``. CUDA (fp16 autocast) is not checked."""
    reason = emulated('bf16') if use_amp and torch.device(device).type == 'cpu' else None
    if reason:
        logger.warning(f'--use_amp / OPTIMIZATION.USE_AMP: {reason}; training runs in fp32 instead')
        return False
    return use_amp
