"""Batched 3D IoU throughput (pairs/s) on one thread.

    python tools/bench/bench_iou.py [--pairs 100000] [--runs 7] [--write]

Two workloads of random pairs: "overlapping" (b is a perturbed copy of a, as in tracking:
almost every pair needs the full polygon clipping) and "uniform" (independent boxes spread
over 20 m x 20 m, most pairs rejected early). After a warm-up call, the median of ``--runs``
timed calls is reported and written to the ``## 3D IoU (tools/bench/bench_iou.py)`` section of
docs/benchmarks.md.
"""
import argparse
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numba  # noqa: E402
import numpy as np  # noqa: E402

from bench_report import add_write_flag, footer, publish  # noqa: E402
from tool_utils import run_main  # noqa: E402
from pcdet_sot.utils.iou3d import boxes_iou3d  # noqa: E402

SECTION = '## 3D IoU (tools/bench/bench_iou.py)'


def make_pairs(rng, n, overlapping):
    a = np.empty((n, 7))
    a[:, 0:2] = rng.uniform(-10, 10, (n, 2))
    a[:, 2] = rng.uniform(-3, 1, n)
    a[:, 3:6] = rng.uniform(0.5, 5.0, (n, 3))
    a[:, 6] = rng.uniform(-np.pi, np.pi, n)
    if not overlapping:
        b = make_pairs(rng, n, overlapping=True)[0]
        return a, b
    b = a.copy()
    b[:, 0:3] += rng.normal(0, 0.3, (n, 3))
    b[:, 3:6] *= rng.uniform(0.8, 1.25, (n, 3))
    b[:, 6] += rng.normal(0, 0.3, n)
    return a, b


def time_pairs(a, b, runs):
    boxes_iou3d(a, b)  # warm-up (compilation / cache load)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        boxes_iou3d(a, b)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--pairs', type=int, default=100_000)
    parser.add_argument('--runs', type=int, default=7)
    parser.add_argument('--seed', type=int, default=0)
    add_write_flag(parser)
    args = parser.parse_args()

    numba.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    rows = []
    for name, overlapping in (('overlapping', True), ('uniform', False)):
        a, b = make_pairs(rng, args.pairs, overlapping)
        seconds = time_pairs(a, b, args.runs)
        nonzero = float((boxes_iou3d(a, b) > 0).mean())
        rows.append((name, nonzero, seconds, args.pairs / seconds))
        print(f'{name:12s} {args.pairs} pairs ({nonzero:.0%} overlapping): median {seconds * 1e3:.2f} ms '
              f'-> {args.pairs / seconds / 1e6:.2f} M pairs/s (1 thread)')

    table = '\n'.join(f'| {name} | {nonzero:.0%} | {seconds * 1e3:.2f} | {rate / 1e6:.2f} |'
                      for name, nonzero, seconds, rate in rows)
    body = f"""
`boxes_iou3d` on {args.pairs} random pairs, one numba thread, median of {args.runs} runs after a
warm-up call. "overlapping": b is a perturbed copy of a (tracking-like, full clipping almost
always); "uniform": independent boxes in a 20 m x 20 m area (most pairs rejected early).

| workload | pairs with IoU > 0 | median time (ms) | M pairs/s |
|---|---|---|---|
{table}

{footer(f'random boxes, seed {args.seed}', ' (1 numba thread used)')}
"""
    publish(SECTION, body, write=args.write)


if __name__ == '__main__':
    run_main(main)
