"""Per-keyframe cost of NuScenesTrackingDataset through nuscenes-devkit, one process.

    python tools/bench/bench_nuscenes.py [--runs 200] [--write]

No nuScenes data is needed: the tiny test database (tests/nuscenes_tiny.py) is written to a
temporary folder and its scans are replaced by ``SCAN_POINTS``-point random ones. Timed per COORDINATE_FRAME: ``get_points`` (read the ``.pcd.bin`` through the
devkit, checks, and for ``global`` the sensor -> ego -> global transform) and the lazy label
build of a scene (instance chains + devkit ``Box`` conversion), per annotation. The table goes
to the ``## nuScenes data (tools/bench/bench_nuscenes.py)`` section of
docs/benchmarks.md.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numpy as np  # noqa: E402
from easydict import EasyDict  # noqa: E402

from pcdet_sot.config import ROOT_DIR  # noqa: E402
from pcdet_sot.datasets.nuscenes import NuScenesTrackingDataset  # noqa: E402
from bench_report import add_write_flag, footer, publish  # noqa: E402
from tool_utils import run_main  # noqa: E402

sys.path.insert(0, str(ROOT_DIR / 'tests'))
from nuscenes_tiny import VERSION, write_tiny_nuscenes  # noqa: E402

SECTION = '## nuScenes data (tools/bench/bench_nuscenes.py)'
SCAN_POINTS = 34720


def bench(runs):
    world = write_tiny_nuscenes(Path(tempfile.mkdtemp(prefix='bench_nuscenes_')))
    rng = np.random.default_rng(0)
    for path in world.lidar_files.values():
        rng.uniform(-50, 50, (SCAN_POINTS, 5)).astype(np.float32).tofile(path)
    rows = []
    for frame in ('global', 'sensor'):
        cfg = EasyDict(VERSION=VERSION, SCENES={'val': ['tiny-0002']}, COORDINATE_FRAME=frame)
        ds = NuScenesTrackingDataset(cfg, split='val', root_path=world.root)
        frames = ds.frame_ids('tiny-0002')
        ds.get_points('tiny-0002', 0)
        cpu, wall = [], []
        for i in range(runs):
            c0, t0 = time.thread_time(), time.perf_counter()
            ds.get_points('tiny-0002', frames[i % len(frames)])
            cpu.append(time.thread_time() - c0)
            wall.append(time.perf_counter() - t0)
        label_cpu, label_wall = [], []
        for _ in range(max(runs // 4, 5)):
            ds._annotations.clear()
            c0, t0 = time.thread_time(), time.perf_counter()
            n = len(ds.get_annotations('tiny-0002')['frames'])
            label_cpu.append((time.thread_time() - c0) / n)
            label_wall.append((time.perf_counter() - t0) / n)
        rows.append((frame, 1e3 * np.median(cpu), 1e3 * np.median(wall),
                     1e6 * np.median(label_cpu), 1e6 * np.median(label_wall)))
    return rows


def section(rows, runs):
    lines = [f'`NuScenesTrackingDataset` on the tiny test database with {SCAN_POINTS}-point synthetic scans,',
             'page cache warm, medians after a warm-up, CPU time of the benchmark thread and',
             'wall clock in brackets. get_points = read the `.pcd.bin` through the',
             "devkit's `LidarPointCloud` + size / finiteness checks (+ sensor -> ego -> global for `global`);",
             'labels = the lazy per-scene build (instance chains, devkit `Box` conversion), per annotation',
             '(built once per scene and cached).', '',
             '| COORDINATE_FRAME | get_points (ms / keyframe) | labels (us / annotation) |', '|---|---|---|']
    lines += [f'| {f} | {pc:.2f} ({pw:.2f}) | {ac:.0f} ({aw:.0f}) |' for f, pc, pw, ac, aw in rows]
    lines += ['', footer(f'the tiny synthetic nuScenes database of tests/nuscenes_tiny.py ({VERSION})'), '']
    return '\n'.join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=200)
    add_write_flag(parser)
    args = parser.parse_args()
    text = section(bench(args.runs), args.runs)
    publish(SECTION, text, write=args.write)


if __name__ == '__main__':
    run_main(main)
