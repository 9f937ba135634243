"""The fp32 matrix products of the small models, run by torch and by ONNX Runtime (issue 18):

    python tools/bench/bench_gemm.py [--write]

Each row is one ``nn.Linear`` shape that the small PillarTrack Car network runs (rows M x in K ->
out N; M = 2 to 128 at batch 1, 8192 for a 64-object chunk of ``track_batch``), timed on one
thread as ``torch.nn.functional.linear`` (torch's BLAS) and as a one-node ONNX Runtime session
(its own GEMM, what ``TEST.FAST_PATH.DENSE_ENGINE onnxruntime`` runs), interleaved, median of
many calls. Which of the two dense engines is faster on a machine follows mostly from this
table: the small models' time is in these products and in per-operation costs.
"""
import argparse
import io
import sys
import time
import warnings
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads)
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

from pcdet_sot.inference.ort_graphs import ort_session  # noqa: E402

from bench_report import add_write_flag, load_stamp, publish, section  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## fp32 matrix products: torch and ONNX Runtime (tools/bench/bench_gemm.py)'
# (M, K, N, where the small Car network runs it)
SHAPES = ((2, 256, 2048, 'stage 4 MLP in, batch 1'), (2, 2048, 256, 'stage 4 MLP out, batch 1'),
          (2, 1152, 256, 'stage 4 patch embedding as a product, batch 1'), (16, 64, 64, 'decoder queries, batch 1'),
          (64, 64, 64, 'neck / encoder tokens, batch 1'), (128, 32, 256, 'stage 1 MLP in, batch 1'),
          (128, 256, 32, 'stage 1 MLP out, batch 1'), (8192, 32, 256, 'stage 1 MLP in, 64 objects'),
          (8192, 256, 32, 'stage 1 MLP out, 64 objects'), (4096, 64, 64, 'neck tokens, 64 objects'))


def ort_linear(layer, x, threads=1):
    """A one-node ONNX Runtime session of ``layer`` (``threads`` intra-op threads, the session
    settings of the ORT graphs): ``fn(numpy x) -> y``."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        torch.onnx.export(layer, (x,), buffer, input_names=['x'], output_names=['y'], dynamo=False)
    session = ort_session(buffer.getvalue(), threads)
    return lambda array: session.run(['y'], {'x': array})[0]


def time_pair(fns, calls):
    """Median seconds per call of each function, the calls interleaved (one of each per round)."""
    times = [[] for _ in fns]
    for rnd in range(calls + 3):
        for fn, out in zip(fns, times):
            start = time.perf_counter()
            fn()
            if rnd >= 3:
                out.append(time.perf_counter() - start)
    return [float(np.median(t)) for t in times]


def measure(calls):
    torch.set_num_threads(1)
    rows = []
    for m, k, n, where in SHAPES:
        torch.manual_seed(0)
        layer = nn.Linear(k, n).eval()
        x = torch.randn(m, k)
        run_ort, array = ort_linear(layer, x), x.numpy()
        with torch.inference_mode():
            np.testing.assert_allclose(run_ort(array), layer(x).numpy(), rtol=1e-4, atol=1e-4)
            reps = max(5, min(calls, int(2e9 / (2 * m * k * n))))
            t_torch, t_ort = time_pair([lambda: layer(x), lambda: run_ort(array)], reps)
        flops = 2 * m * k * n
        rows.append(f'| {m} x {k} -> {n} | {where} | {1e6 * t_torch:.1f} | {flops / t_torch / 1e9:.1f} | '
                    f'{1e6 * t_ort:.1f} | {flops / t_ort / 1e9:.1f} | {t_torch / t_ort:.2f}x |')
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--calls', type=int, default=300, help='timed calls per shape and engine (at most)')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    stamp = load_stamp()
    rows = measure(args.calls)
    body = (f'One `nn.Linear` (fp32, bias) per row, 1 thread: `torch.nn.functional.linear` against a one-node '
            f'ONNX Runtime session of the same layer (its input and output as numpy arrays, the session call '
            f'included), interleaved, median µs per call; GFLOP/s = 2 M K N over that time. *torch / ORT*: how '
            f'many times longer torch takes. {stamp}.')
    publish(SECTION, section(body, ['rows x in -> out', 'where', '>torch µs', '>torch GFLOP/s', '>ORT µs',
                                    '>ORT GFLOP/s', '>torch / ORT'], rows, 'random matrices', ', 1 thread'),
            write=args.write)


if __name__ == '__main__':
    run_main(main)
