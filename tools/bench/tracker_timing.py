"""Timing machinery of the speed tools (bench_tracker.py, bench_speed.py, bench_train.py): stage
timers, the frame loader, the interleaved timing loop, flop counting with the TorchScript graphs
set aside, child processes and whole commands timed."""
import contextlib
import copy
import dataclasses
import os
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from torch.utils.flop_counter import FlopCounterMode

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.datasets import KittiTrackingDataset
from pcdet_sot.inference.fast_path import FastPathOptions
from pcdet_sot.models.model_utils import flops as _flops  # noqa: F401  (registers the CPU attention formula)


def config_options(cfg, **overrides):
    """``cfg``'s ``TEST.FAST_PATH`` changed by ``overrides`` only: a benchmark path as a user of
    that config gets it (the small configs' DENSE_ENGINE kept where the variant does not set it)."""
    return dataclasses.replace(FastPathOptions.from_config(cfg.TEST), **overrides)


class StageTimer:
    """``with timer(name):`` adds the block's wall time to ``timer.frame[name]``."""

    def __init__(self):
        self.frame = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, name):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.frame[name] += time.perf_counter() - start

    def wrap(self, fn, name):
        def timed(*args, **kwargs):
            with self(name):
                return fn(*args, **kwargs)
        return timed


def frame_objects(root, data_config, seq, frame):
    """The scan, the boxes (M, 7) and the class names of the labelled objects (not DontCare) of one
    KITTI-layout frame."""
    cfg = copy.deepcopy(data_config)
    cfg.SPLITS = {'test': [int(seq)]}
    frames = KittiTrackingDataset(cfg, 'test', root_path=root)
    ann = frames.get_frame(seq, frame)
    keep = [i for i, name in enumerate(ann['names']) if name != 'DontCare']
    return frames.get_points(seq, frame), ann['boxes'][keep], [ann['names'][i] for i in keep]


def load_frame(root, data_config, seq, frame, obj):
    """The scan and the box of the first ``obj`` object (a class name) of one KITTI-layout frame."""
    points, boxes, names = frame_objects(root, data_config, seq, frame)
    if obj not in names:
        raise ValueError(f'no {obj} in frame {frame} of sequence {seq} under {root}; there are {sorted(set(names))}')
    return points, boxes[names.index(obj)]


class Entry:
    """One (config, variant) tracker and its measurements."""

    def __init__(self, config, variant, tracker, runner, flop_fn):
        self.config, self.variant, self.tracker, self.runner, self.flop_fn = config, variant, tracker, runner, flop_fn
        self.times, self.stages, self.status = [], [], Counter()

    def release(self):
        """Drop the tracker and its runner (graphs, sessions), keeping the measurements: a paper-size
        block's runners hold GBs, and the next thread count builds its own."""
        self.tracker = self.runner = self.flop_fn = None


def sample_of(tracker, points):
    """The network input the tracker's next step would build (read-only)."""
    proc, center = tracker.processor, tracker.search_center()
    return proc.prepare_sample(tracker.template_points(), proc.crop_search(points, center), tracker.size.copy(),
                               center, search_heading=tracker.prev_box[6])


def executed_gflop(entry, points):
    with FlopCounterMode(display=False) as counter, eager_modules(entry.runner):
        if entry.flop_fn is not None:
            entry.flop_fn(entry.tracker)
        else:
            entry.tracker.track(points)
    return counter.get_total_flops() / 1e9


@contextlib.contextmanager
def eager_modules(runner):
    """The runner's modules run eagerly and on this thread inside: TorchScript graphs do not run
    under FlopCounterMode, nor do the chunk threads of BATCH_THREADS (a dispatch mode is per
    thread); the eager modules in one chunk execute the same matrix products."""
    saved = {name: getattr(runner, name, None) for name in ('graphs', 'batch_threads')}
    for name, value in saved.items():
        if value is not None:
            setattr(runner, name, None)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is not None:
                setattr(runner, name, value)


def warm_up(entries, points_of, frames):
    for e in entries:
        for _ in range(frames):
            e.tracker.track(points_of[e.config])


def run_block(entries, points_of, frames, timer, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(frames):
        for i in rng.permutation(len(entries)):  # a new order every round: no fixed predecessor
            e = entries[i]
            timer.frame = defaultdict(float)
            start = time.perf_counter()
            e.tracker.track(points_of[e.config])
            total = time.perf_counter() - start
            stages = dict(timer.frame)
            stages['other'] = total - sum(stages.values())
            e.times.append(total)
            e.stages.append(stages)
            e.status[e.tracker.last_status] += 1


def run_child(code, argv, what, env=None):
    """``{KEY: float}`` of the ``KEY value`` lines a child process (``python -c code argv``, ``{tools}``
    in ``code`` replaced by this folder) prints."""
    done = subprocess.run([sys.executable, '-c', code.format(tools=str(Path(__file__).resolve().parent)), *argv],
                          capture_output=True, text=True, timeout=1800, cwd=ROOT_DIR, env=env)
    values = dict(ln.split()[:2] for ln in done.stdout.splitlines() if ln[:1].isupper() and len(ln.split()) == 2)
    if done.returncode or not values:
        raise RuntimeError(f'{what} failed:\n{done.stderr[-2000:]}')
    return {k: float(v) for k, v in values.items()}


def timed_command(argv):
    """Wall seconds of ``python argv`` from the repository root, with the default thread settings."""
    env = {k: v for k, v in os.environ.items() if k not in ('OMP_WAIT_POLICY', 'OMP_NUM_THREADS')}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *argv], env=env, capture_output=True, text=True, timeout=1800,
                          cwd=ROOT_DIR)
    if done.returncode:
        raise RuntimeError(f'{" ".join(argv)} failed:\n{done.stderr[-2000:]}')
    return time.perf_counter() - start
