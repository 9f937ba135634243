"""Whether this CPU runs bf16 and int8 natively: the one check behind ``TEST.FAST_PATH.BF16`` /
``TEST.FAST_PATH.INT8`` (:class:`pcdet_sot.inference.runner.TorchRunner` refuses them, raising
:class:`EmulatedOnThisCpu`) and ``tools/train.py --use_amp`` / ``OPTIMIZATION.USE_AMP`` (bf16
autocast on the CPU: :func:`training_autocast` falls back to fp32 with a logged warning).

- bf16 is native with AVX512-BF16 or AMX (``torch.cpu._is_avx512_bf16_supported()``,
  ``torch.cpu._is_amx_tile_supported()``). Without them oneDNN emulates it: on an AMD EPYC
  with AVX2 only, the paper-size ``pillartrack_car`` took 1471 ms per frame in bf16 against
  144 ms in fp32 (1 thread; issue 31).
- int8 (dynamic quantization of the Linear layers, fbgemm) is native from AVX2 on
  (``torch.cpu._is_avx2_supported()``: its int8 dot products; AVX512-VNNI / AVX-VNNI,
  ``torch.cpu._is_vnni_supported()``, only make them faster). On that AVX2 EPYC the paper-size
  model ran 116.8 ms in int8 against 143.9 ms in fp32 TorchScript graphs, so VNNI is not required.

Only x86 CPUs are checked (the flags are x86 ones; on ARM, int8 runs QNNPACK's NEON kernels), and
only the CPU: a CUDA device is never checked.
"""
import platform

import torch

BF16_COST = ('about 10x slower than fp32 (1471 ms against 144 ms per frame for the paper-size pillartrack_car '
             'on an AVX2-only AMD EPYC, 1 thread; README, Speed and deployment)')
INT8_COST = 'its cost is not measured here; on an AVX2 CPU the paper-size model ran 116.8 ms in int8 against 143.9 ms'


def is_x86():
    return platform.machine().lower() in ('x86_64', 'amd64', 'i386', 'i686')


def cpu_name():
    return torch.cpu.get_capabilities().get('cpu_name') or platform.processor() or 'unknown CPU'


def native_bf16():
    """Whether this CPU has bf16 instructions (AVX512-BF16 or AMX); True off x86 (not checked)."""
    return not is_x86() or torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()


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


class EmulatedOnThisCpu(RuntimeError):
    """A bf16 / int8 setting this CPU would emulate (:func:`refuse_emulated`)."""


def refuse_emulated(device, settings):
    """Raise :class:`EmulatedOnThisCpu` for the first ``(key, dtype, on)`` of ``settings`` that is
    on and that this CPU would emulate; nothing on a device other than the CPU."""
    if torch.device(device).type != 'cpu':
        return
    for key, dtype, on in settings:
        reason = emulated(dtype) if on else None
        if reason:
            raise EmulatedOnThisCpu(f'{key} True: {reason}; set {key} False (or run on a CPU with native {dtype}; '
                                    f'TorchRunner(..., allow_emulated=True) runs it anyway, to measure that cost)')


def training_autocast(device, use_amp, logger):
    """Whether training runs under autocast: ``use_amp`` (``--use_amp`` / ``OPTIMIZATION.USE_AMP``)
    unless the device is the CPU and it would emulate bf16 there; then fp32, with a warning on
    ``logger``. CUDA (fp16 autocast) is not checked."""
    reason = emulated('bf16') if use_amp and torch.device(device).type == 'cpu' else None
    if reason:
        logger.warning(f'--use_amp / OPTIMIZATION.USE_AMP: {reason}; training runs in fp32 instead')
        return False
    return use_amp
