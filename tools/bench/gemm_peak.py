"""How fast this machine's GEMMs run (fp32: the better of ``torch.matmul`` and an ONNX Runtime
MatMul, since the ORT graphs run their products in ORT's own kernels; bf16 ``torch.matmul``; an
int8 dynamic-quantized ``nn.Linear``): the peak that tools/bench/bench_tracker.py holds each
variant's FLOP/s against."""
import importlib.util
import time

import numpy as np
import torch
import torch.nn as nn

from pcdet_sot.inference.graphs import frozen_trace
from pcdet_sot.inference.quantize import quantize_linear_int8

GEMM_DTYPES = ('float32', 'bfloat16', 'int8')


def ort_square_gemm(n, threads):
    """One (n, n) x (n, n) fp32 product in a one-node ONNX Runtime session (``threads`` intra-op
    threads, the session settings of the ORT graphs: bench_gemm.ort_linear)."""
    from bench_gemm import ort_linear
    x = torch.randn(n, n)
    run, array = ort_linear(nn.Linear(n, n, bias=False), x, threads), x.numpy()
    return lambda: run(array)


def square_gemm(dtype, n):
    """A function computing one (n, n) x (n, n) product: torch.matmul in ``float32`` / ``bfloat16``;
    ``int8``: an nn.Linear(n, n) dynamically quantized as ``TEST.FAST_PATH.PRECISION int8`` does (the
    activation quantization included) on n fp32 rows."""
    if dtype == 'int8':
        layer = quantize_linear_int8(nn.Sequential(nn.Linear(n, n, bias=False)))
        x = torch.randn(n, n)
        return lambda: layer(x)
    a, b = (torch.randn(n, n, dtype=getattr(torch, dtype)) for _ in range(2))
    return lambda: torch.matmul(a, b)


def gemm_throughput(threads, sizes=(1024, 2048), repeats=7, dtypes=GEMM_DTYPES):
    """``{(dtype name, threads): GFLOP/s}`` of ``dtypes``: median of ``repeats`` square GEMMs, best
    size; float32 the better of torch and ONNX Runtime (where onnxruntime is installed). Ask only
    for the dtypes a benchmark holds rows against: an emulated bf16 product of 2048 takes many
    seconds a call (AVX2 without AVX512-BF16)."""
    out = {}
    for num in threads:
        torch.set_num_threads(num)
        for dtype in dtypes:
            out[(dtype, num)] = best_rate(lambda n, dtype=dtype: square_gemm(dtype, n), sizes, repeats)
        if 'float32' in dtypes and importlib.util.find_spec('onnxruntime') is not None:
            out[('float32', num)] = max(out[('float32', num)],
                                        best_rate(lambda n, num=num: ort_square_gemm(n, num), sizes, repeats))
    return out


def best_rate(make_gemm, sizes, repeats):
    """GFLOP/s of ``make_gemm(n)()``, an (n, n) x (n, n) product: the median of ``repeats`` calls
    after 2, at the best of ``sizes``."""
    best = 0.0
    for n in sizes:
        gemm = make_gemm(n)
        with torch.inference_mode():
            for _ in range(2):
                gemm()
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                gemm()
                times.append(time.perf_counter() - start)
        best = max(best, 2 * n ** 3 / float(np.median(times)) / 1e9)
    return best


class AbovePeak(RuntimeError):
    """A measured rate above the GEMM peak it is held against (:func:`percent_of_peak`)."""


def percent_of_peak(row, rate, peak, threads, peak_name='fp32 GEMM peak'):
    """``100 * rate / peak``: a row's executed GFLOP/s as a share of this machine's GEMM rate at
    the row's ``threads``. Above 100 % the number is not a share of anything (the row ran on more
    threads than counted, or its FLOP count or the peak is wrong), so it raises :class:`AbovePeak`
    naming the row, the rate, the peak and the threads instead of being published."""
    percent = 100 * rate / peak
    if percent > 100:
        raise AbovePeak(f'{row}: {rate:.1f} GFLOP/s on {threads} thread(s) is {percent:.0f} % of the {peak_name} '
                        f'({peak:.1f} GFLOP/s at {threads} thread(s)); a share above 100 % means the row ran on '
                        f'more threads than {threads}, or its FLOP count or that peak is wrong')
    return percent


def gemm_dtype(variant):
    """The GEMM a variant's linear layers run on (its % of GEMM peak is against that one)."""
    return 'int8' if 'int8' in variant else 'bfloat16' if 'bf16' in variant else 'float32'


def onednn_fp32_throughput(threads, sizes=(1024, 2048), repeats=7):
    """GFLOP/s of fp32 (n, n) x (n, n) products as oneDNN runs them: a frozen traced ``nn.Linear``
    with oneDNN fusion (:func:`pcdet_sot.inference.graphs.frozen_trace`), the form of the fused
    dense graphs' layers (oneDNN fusion, every CPU runner); median of ``repeats``, best size."""
    torch.set_num_threads(threads)

    def linear(n):
        x = torch.randn(n, n)
        graph = frozen_trace(nn.Linear(n, n, bias=False).eval(), x, fuse=True, name='GEMM')
        return lambda: graph(x)
    return best_rate(linear, sizes, repeats)
