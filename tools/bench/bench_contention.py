"""The small models beside a busy core (issue 18, goal 4), one section of docs/benchmarks.md:

    python tools/bench/bench_contention.py [--write]

* per-frame time of the small Car model on the real scan ``velodyne/0000/000000.bin`` with 1 or 2
  torch threads and each OpenMP wait policy, one fresh process per setting, on an idle machine
  and beside a ``while True: pass`` process that this tool starts and stops;
* the wall time of whole user commands (``tools/test.py``, ``tools/demo.py``) with their default
  threads, idle and beside that busy process.
"""
import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads)

from bench_report import add_write_flag, load_stamp, publish, section  # noqa: E402
from fixtures import CAR_CFG, CAR_CKPT, SCAN, SYNTHETIC_DATA, synthetic_tracklets  # noqa: E402
from tool_utils import KITTI_TRAINING, run_main  # noqa: E402
from tracker_timing import run_child, timed_command  # noqa: E402

SECTION = '## Small-model speed: a busy core (tools/bench/bench_contention.py)'
FRAME_SECTION = '## Small-model speed: one object, one thread (tools/bench/bench_speed.py --parts frame)'


CHILD = '''
import os, sys, time
if os.environ.get('OMP_WAIT_POLICY') is None:
    import torch  # before pcdet_sot: the OpenMP default (spin) stays
import numpy as np, torch
sys.path[:0] = [{tools!r}, os.path.dirname({tools!r})]
import fixtures as f
from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file
from pcdet_sot.inference.runner import TorchRunner
from pcdet_sot.tracking.builder import build_model
from tracker_timing import config_options
torch.set_num_threads(int(sys.argv[1]))
cfg = cfg_from_yaml_file(f.CAR_CFG)
model = build_model(cfg, ROOT_DIR / f.CAR_CKPT, torch.device('cpu'))
points, boxes, names = f.real_scan(cfg)
tracker = f.tracker_of(cfg, model, TorchRunner(model, config_options(cfg)))
tracker.init(points, boxes[names.index('Van')])
for _ in range(3):
    tracker.track(points)
times = []
for _ in range(int(sys.argv[2])):
    start = time.perf_counter(); tracker.track(points); times.append(time.perf_counter() - start)
print('MEDIAN_MS', 1000 * float(np.median(times)))
'''
# (torch threads, OMP_WAIT_POLICY (None: pcdet_sot's default))
CONTENTION_SETTINGS = (('1', None), ('2', 'unset'), ('2', 'PASSIVE'), ('2', 'ACTIVE'))


@contextlib.contextmanager
def busy_core():
    """A ``while True: pass`` process for the block's duration (it keeps one core busy)."""
    loop = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        yield
    finally:
        loop.kill()
        loop.wait()


def contention_run(threads, policy, frames):
    env = {k: v for k, v in os.environ.items() if k not in ('OMP_WAIT_POLICY', 'OMP_NUM_THREADS')}
    if policy not in (None, 'unset'):
        env['OMP_WAIT_POLICY'] = policy
    code = CHILD
    if policy is None:   # the default of a pcdet_sot process
        code = code.replace("if os.environ.get('OMP_WAIT_POLICY') is None:", 'if False:')
    return run_child(code, [threads, str(frames)], f'contention child ({threads} threads, {policy})', env)['MEDIAN_MS']


def contention_part(args):
    rows = []
    for threads, policy in CONTENTION_SETTINGS:
        idle = contention_run(threads, policy, args.contention_frames)
        with busy_core():
            busy = contention_run(threads, policy, args.contention_frames)
        shown = {None: 'PASSIVE (pcdet_sot default)', 'unset': 'unset (torch imported first)'}.get(policy, policy)
        rows.append(f"| {threads} | {shown} | {busy / idle:.2f}x |")
    body = (f'The shipped small Car model on the Van of `velodyne/0000/000000.bin`, batch 1: the median time per '
            f'frame over {args.contention_frames} frames beside a busy core over that idle, one fresh process per '
            f'row and setting; *busy*: beside a `while True: pass` process that the tool starts and stops (the '
            f'frame time itself is the *today* column of `{FRAME_SECTION}`). {load_stamp()}.')
    per_frame = section(body, ['>torch threads', 'OMP_WAIT_POLICY', '>busy / idle'],
                        rows, SCAN)
    return per_frame + '\n\n' + wall_times(args)


def wall_commands(tracklets, out):
    """(name, argv) of the user commands timed whole: their defaults (threads, policy) untouched."""
    return [('tools/test.py, small Car, shipped weights', [
                'tools/test.py', '--cfg_file', CAR_CFG, '--ckpt', CAR_CKPT, '--max_tracklets', str(tracklets),
                '--output_root', str(out)]),
            ('tools/demo.py --classes Car', [
                'tools/demo.py', '--classes', 'Car', '--max_tracklets', str(tracklets), '--num_plots', '0',
                '--output_dir', str(out / 'demo')])]


def wall_times(args):
    """Wall time of whole user commands, idle and beside a busy core."""
    synthetic_tracklets(0, SYNTHETIC_DATA)   # the test sequences, made when absent
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_contention_') as tmp:
        for name, argv in wall_commands(args.wall_tracklets, Path(tmp)):
            timed_command(argv)   # warm-up: page cache, numba cache
            idle = timed_command(argv)
            with busy_core():
                busy = timed_command(argv)
            rows.append(f'| {name} | {idle:.1f} | {busy:.1f} | {busy / idle:.2f}x |')
    body = (f'Wall time of whole commands as a user runs them (default threads and wait policy, '
            f'`--max_tracklets {args.wall_tracklets}`, the first {args.wall_tracklets} synthetic Car test '
            f'tracklets), after one warm-up run; *busy*: beside a `while True: pass` process that the tool starts '
            f'and stops. {load_stamp()}.')
    return section(body, ['command', '>idle s', '>beside a busy core s', '>busy / idle'], rows,
                   'synthetic KITTI-format test split (data/synthetic_kitti)')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--contention_frames', type=int, default=30, help='timed frames per process')
    parser.add_argument('--wall_tracklets', type=int, default=6, help='tracklets of the timed whole commands')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    if not (KITTI_TRAINING / 'velodyne' / '0000' / '000000.bin').exists():
        parser.error(f'the real scan is missing under {KITTI_TRAINING} (set PCDET_SOT_SHARED_DATA)')
    publish(SECTION, contention_part(args), write=args.write)


if __name__ == '__main__':
    run_main(main)
