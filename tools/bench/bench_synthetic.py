"""Synthetic data generation speed on one core: frames per second for ~120k-point frames.

    python tools/bench/bench_synthetic.py [--sequences 3] [--frames 100] [--write]

Per frame, each stage is timed in CPU time of the (only) benchmark thread: placing the scene's
primitives in the LiDAR frame (``Scene.frame``), the ray cast + point post-processing
(``Lidar.scan``), the label lines, writing the ``.bin``. The simulation of a whole sequence
(street layout, traffic) is timed per sequence and spread over its frames. Medians; the
numba cache is warmed first. The end-to-end rate of ``generate_dataset`` (wall clock) is
measured too. Results go to the ``## Synthetic data generation (tools/bench/bench_synthetic.py)``
section of docs/benchmarks.md.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numba  # noqa: E402
import numpy as np  # noqa: E402

from pcdet_sot.datasets.synthetic import GENERATOR_VERSION, Lidar, generate_dataset, sequence_inputs  # noqa: E402
from pcdet_sot.datasets.synthetic.labels import label_lines  # noqa: E402
from bench_report import add_write_flag, footer, publish  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## Synthetic data generation (tools/bench/bench_synthetic.py)'
STAGES = ('frame', 'scan', 'labels', 'write')


def _timed(fn, *args):
    t0 = time.thread_time()
    out = fn(*args)
    return out, time.thread_time() - t0


def bench(num_sequences, num_frames, out_dir):
    lidar = Lidar(seed=0)
    sequence_inputs(0, 0, 2, lidar)  # warm-up: numba cache load
    per_frame = {s: [] for s in STAGES}
    sim, points = [], []
    for seq in range(num_sequences):
        (scene, calib, noise), t_sim = _timed(sequence_inputs, 0, seq, num_frames, lidar)
        sim.append(t_sim)
        for k in range(num_frames):
            f, t = _timed(scene.frame, k)
            per_frame['frame'].append(t)
            (pts, potential, visible, _), t = _timed(lidar.scan, f.prims, f.owner, f.ground, len(f.names), noise)
            per_frame['scan'].append(t)
            _, t = _timed(label_lines, k, f.boxes, f.names, f.track_ids, potential, visible, calib)
            per_frame['labels'].append(t)
            _, t = _timed(pts.tofile, str(Path(out_dir) / f'{seq}_{k}.bin'))
            per_frame['write'].append(t)
            points.append(pts.shape[0])
    med = {s: 1e3 * float(np.median(v)) for s, v in per_frame.items()}
    med['simulation'] = 1e3 * float(np.median(sim)) / num_frames
    med['total'] = sum(med.values())
    return med, points


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--sequences', type=int, default=3)
    parser.add_argument('--frames', type=int, default=100)
    add_write_flag(parser)
    args = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    numba.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        med, points = bench(args.sequences, args.frames, tmp)
        t0 = time.perf_counter()
        generate_dataset(Path(tmp) / 'dataset', args.sequences, args.frames, seed=1)
        e2e = args.sequences * args.frames / (time.perf_counter() - t0)
    cells = ' | '.join(f'{med[s]:.1f}' for s in (*STAGES, 'simulation'))
    body = f"""Median time per frame on one core (numba threads = 1, process pinned to one core), in ms of
CPU time of the benchmark thread, over {args.sequences} sequences x {args.frames} frames (seed 0):
{int(np.median(points))} points per frame (median; {min(points)}-{max(points)}), 64 beams x 2000
azimuth steps. frame = primitives of the scene in the LiDAR frame; scan = numba ray cast
against ground + boxes + cylinders and the point post-processing (noise, dropout, intensity);
labels = KITTI label lines (camera boxes, 2D boxes, occlusion); write = the `.bin`;
simulation = street layout + traffic simulation of a sequence, divided by its frames.

| frame | scan | labels | write | simulation | **total** | **frames / s** |
|---|---|---|---|---|---|---|
| {cells} | **{med['total']:.1f}** | **{1e3 / med['total']:.1f}** |

End to end, `generate_dataset(..., {args.sequences}, {args.frames})` (wall clock, label and calib files,
2 cores shared with other jobs): {e2e:.1f} frames/s.

Goal: >= 10 frames/s on one core for 120k-point frames.

{footer(f'generated in a temporary folder, generator version {GENERATOR_VERSION}, seed 0', ' (1 used)')}"""
    publish(SECTION, body, write=args.write)


if __name__ == '__main__':
    run_main(main)
