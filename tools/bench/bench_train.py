"""Training speed of the small Car config: the data pipeline and the training step (issue 18, goal 5).

    python tools/bench/bench_train.py [--batches 12] [--write]
    python tools/bench/bench_train.py --parts profile [--steps 20] [--profile_cfg CFG] [--write]
    python tools/bench/bench_train.py --parts speedups [--steps 20] [--profile_cfg CFG] [--write]

``--parts section`` (the default): three measurements, written to the ``## Training speed
(tools/bench/bench_train.py)`` section of docs/benchmarks.md with ``--write`` (printed in any case):

* **pipeline**: training pairs per second of the DataLoader alone (``make_training_pair``:
  scan reads, crops, augmentation, pillarization, collate), with 0 workers (the main process)
  and with 1 worker;
* **step**: seconds per training iteration of the network alone (forward, loss, backward,
  optimizer step) on batches drawn beforehand, PVTv2's spatial reduction as the convolution
  module (*before*, the form of commit 1bece5e) and as one matrix product over patches
  (*today*, ``pvt_v2.patch_conv``), interleaved in one process, each path training its own copy
  of one initialisation on the same batches;
* **loop**: seconds per iteration of the whole loop (DataLoader + step) with the documented
  worker count (:func:`pcdet_sot.utils.threads.default_workers`, what ``tools/train.py`` uses),
  with no worker and with one worker more; the pipeline is the bottleneck where the loop takes much longer
  than the step.

The pairs are drawn in training mode from the synthetic test sequences (made when absent, as
the demo does): the train split is 3.9 GB to make, and a pair's work does not depend on the split.
Torch runs with its default threads (the cores), as in ``tools/train.py``.

``--parts profile``: one thread; the data pipeline's parts (scan read, crop, pillarize, collate)
timed on the batches it draws (no worker), then ``--steps`` training steps on them after 3 warm-up
steps under torch.profiler, the time per model module (forward and its backward), loss and
optimizer (train_profile.py), and the ops of most self CPU time; section ``## Training step
profile (tools/bench/bench_train.py --parts profile)``. ``--profile_cfg`` (the KITTI replay small
Car) draws pairs from its own DATA_PATH, train split. ``--parts speedups``: the step with each of
its speed-ups added in turn to the old forms, interleaved at one thread, and the loss curve against
the old forms' (section ``## Training step speed-ups (tools/bench/bench_train.py --parts speedups)``).
"""
import argparse
import copy
import random
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.utils.threads import default_workers  # noqa: E402

from bench_report import add_write_flag, load_stamp, publish, section  # noqa: E402
from fixtures import (CAR_CFG, SYNTHETIC_DATA, conv_spatial_reduction, loader, new_model,  # noqa: E402
                      synthetic_tracklets, train_step)
from tool_utils import run_main  # noqa: E402
from train_profile import (pipeline_parts, profile_rows, profile_steps, render_rows, speedup_steps,  # noqa: E402
                           top_ops)

SECTION = '## Training speed (tools/bench/bench_train.py)'
PROFILE_SECTION = '## Training step profile (tools/bench/bench_train.py --parts profile)'
SPEEDUP_SECTION = '## Training step speed-ups (tools/bench/bench_train.py --parts speedups)'
PROFILE_CFG = 'cfgs/kitti_replay_models/pillartrack_small_car.yaml'


def pipeline_rate(cfg, workers, batches, batch_size):
    """Pairs per second of ``batches`` batches after the first (worker start-up left out)."""
    it = iter(loader(cfg, workers, batch_size))
    next(it)
    start = time.perf_counter()
    pairs = sum(int(next(it)['batch_size']) for _ in range(batches))
    return pairs / (time.perf_counter() - start)


def step_times(cfg, batches):
    """Median s per step of each path, interleaved (one step each per batch, random order)."""
    paths = {'before': new_model(cfg), 'today': new_model(cfg)}
    times, rng = {k: [] for k in paths}, random.Random(0)
    for i, batch in enumerate(batches):
        order = list(paths)
        rng.shuffle(order)
        for key in order:
            own = copy.deepcopy(batch)   # each path converts its own copy (outside the timed step)
            start = time.perf_counter()
            if key == 'before':
                with conv_spatial_reduction():
                    train_step(*paths[key], own)
            else:
                train_step(*paths[key], own)
            if i >= 2:   # warm-up steps
                times[key].append(time.perf_counter() - start)
    return {k: float(np.median(v)) for k, v in times.items()}


def loop_time(cfg, workers, batches, batch_size):
    """Median s per iteration of DataLoader + step over ``batches`` iterations after two."""
    model, optimizer = new_model(cfg)
    times, it = [], iter(loader(cfg, workers, batch_size))
    for i in range(batches + 2):
        start = time.perf_counter()
        train_step(model, optimizer, next(it))
        if i >= 2:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def measure(args):
    cfg = cfg_from_yaml_file(CAR_CFG)
    batch_size = int(cfg.OPTIMIZATION.BATCH_SIZE_PER_GPU)
    synthetic_tracklets(0, SYNTHETIC_DATA)   # the test sequences, made when absent
    rates = {w: pipeline_rate(cfg, w, args.batches, batch_size) for w in (0, 1)}
    it = iter(loader(cfg, 0, batch_size))
    steps = step_times(cfg, [next(it) for _ in range(args.batches + 2)])
    documented = default_workers()
    loops = {w: loop_time(cfg, w, args.batches, batch_size) for w in sorted({0, documented, documented + 1})}
    return batch_size, rates, steps, documented, loops


def render(args, batch_size, rates, steps, documented, loops):
    per_batch = {w: batch_size / r for w, r in rates.items()}
    rows = [f"| pipeline, {w} worker{'s' if w != 1 else ''} | {rates[w]:.1f} pairs / s | "
            f"{per_batch[w]:.3f} s per batch of {batch_size} | |" for w in rates]
    rows += [f"| step, spatial reduction as a conv (before, 1bece5e) | {steps['before']:.3f} s | | |",
             f"| step, as one product over patches (today) | {steps['today']:.3f} s | "
             f"{steps['before'] / steps['today']:.2f}x | |"]
    rows += [f"| loop, {w} worker{'s' if w != 1 else ''}{' (documented default)' if w == documented else ''} | "
             f"{loops[w]:.3f} s | | {loops[w] / steps['today']:.2f}x the step |" for w in loops]
    body = (f'Small PillarTrack Car (`{CAR_CFG}`), batch {batch_size}, torch default threads '
            f'({torch.get_num_threads()}); pairs drawn in training mode from the synthetic test sequences. '
            f'*Pipeline*: the DataLoader alone, {args.batches} batches after the first. *Step*: forward, loss, '
            f'backward and optimizer step on {args.batches} batches drawn beforehand (after 2 warm-up steps), '
            f'the two forms interleaved in one process. *Loop*: DataLoader and step together, median of '
            f'{args.batches} iterations after 2, with no worker, `tools/train.py`\'s default `--workers` on '
            f'this machine ({documented}) and one more. {load_stamp()}.')
    return section(body, ['measurement', '>rate or time', '>per batch / speed-up', '>loop / step'], rows,
                   'synthetic KITTI-format test split (data/synthetic_kitti)')


def one_thread_batches(args, count):
    """``(cfg, batch size, load stamp, batches, pipeline parts)`` of the profile and speed-up parts:
    torch on one thread, ``count`` training batches of ``--profile_cfg`` drawn in the main process
    (:func:`train_profile.pipeline_parts`)."""
    from pcdet_sot.datasets import build_dataloader

    torch.set_num_threads(1)
    cfg = cfg_from_yaml_file(args.profile_cfg)
    batch_size = int(cfg.OPTIMIZATION.BATCH_SIZE_PER_GPU)
    dataset = build_dataloader(cfg.DATA_CONFIG, batch_size, False, workers=0, training=True, seed=0)[0]
    stamp = load_stamp()
    return (cfg, batch_size, stamp) + tuple(pipeline_parts(dataset, batch_size, count))


def profile_part(args):
    """The ``profile`` part's section: the table of :func:`train_profile.profile_rows` and the top ops."""
    cfg, batch_size, stamp, batches, parts = one_thread_batches(args, args.steps + 3)
    model, optimizer = new_model(cfg)
    plain = []
    for i, batch in enumerate(batches):   # the step without the profiler, on the same batches
        own = copy.deepcopy(batch)
        start = time.perf_counter()
        train_step(model, optimizer, own)
        if i >= 3:
            plain.append(time.perf_counter() - start)
    model, optimizer = new_model(cfg)
    attr, averages, wall = profile_steps(model, optimizer, batches)
    rows, total = profile_rows(attr, args.steps, parts)
    step_ms = float(np.median(plain)) * 1e3
    body = (f'Where a training step of `{args.profile_cfg}` goes (batch {batch_size}, 1 thread): the data '
            f'pipeline\'s parts timed by wall clock on the {len(batches)} batches it drew in the main process '
            f'({parts["total"] * 1e3:.1f} ms per batch), then {args.steps} steps on them after 3 warm-up steps under '
            f'torch.profiler: each op\'s self CPU time given to the module it ran in, its backward to the module '
            f'whose forward made it (tools/bench/train_profile.py). A step took {wall * 1e3:.1f} ms under the '
            f'profiler, {step_ms:.1f} ms (median) without it: {batch_size / step_ms * 1e3:.1f} pairs / s for the step '
            f'alone, {batch_size / (step_ms + parts["total"] * 1e3) * 1e3:.1f} with the pipeline in the main process; '
            f'the table\'s total, {total:.1f} ms, holds the profiler\'s cost. *backward*: autograd\'s own work '
            f'(no forward op made it); *other*: the step\'s Python outside the modules. {stamp}.')
    table = section(body, ['part', '>forward ms', '>backward ms', '>ms per step', '>share'], render_rows(rows),
                    f'{cfg.DATA_CONFIG.DATA_PATH} (train split)')
    ops = '\n'.join(['', 'Ops of most self CPU time:', '', '| op | >self ms per step | >calls per step |'
                      .replace('>', ''), '|---|---:|---:|', *top_ops(averages, args.steps)])
    head, foot = table.rsplit('\n\nMachine:', 1)
    return f'{head}\n{ops}\n\nMachine:{foot}'


def speedups_part(args):
    """The ``speedups`` part's section: each speed-up of the step added in turn to the old forms
    (train_profile.speedup_steps), interleaved, one thread, with the loss curve against the old one."""
    cfg, batch_size, stamp, batches, _ = one_thread_batches(args, args.steps + 2)
    runs = speedup_steps(cfg, batches)
    base_time, base_loss = runs['before']
    rows = []
    for label, (step, losses) in runs.items():
        gap = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(losses, base_loss))
        rows.append(f'| {label} | {step * 1e3:.1f} | {batch_size / step:.1f} | {base_time / step:.2f}x | '
                    f'{losses[-1]:.4f} | {gap:.1e} |')
    body = (f'The training step of `{args.profile_cfg}` (batch {batch_size}, 1 thread; forward, loss, backward, '
            f'optimizer step, no data pipeline) with its speed-ups added one at a time to the old forms '
            f'(tools/bench/train_profile.py: torch\'s per-tensor AdamW loop, the depthwise conv on the 1 x 1 '
            f'stage-4 map, the PFN on every padded slot): each variant trains its own copy of one '
            f'initialisation on the same {len(batches)} batches, one step each per batch in a random order, '
            f'median of the steps after 2. *Loss gap*: the largest relative difference of a step\'s loss '
            f'from the old forms\' over the run. {stamp}.')
    return section(body, ['variant', '>ms per step', '>pairs / s', '>speed-up', '>last loss', '>loss gap'], rows,
                   f'{cfg.DATA_CONFIG.DATA_PATH} (train split)')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--parts', choices=('section', 'profile', 'speedups'), default='section')
    parser.add_argument('--batches', type=int, default=12)
    parser.add_argument('--steps', type=int, default=20, help='profiled / timed steps (--parts profile, speedups)')
    parser.add_argument('--profile_cfg', default=PROFILE_CFG, help='the model of --parts profile')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    if args.parts == 'profile':
        publish(PROFILE_SECTION, profile_part(args), write=args.write)
    elif args.parts == 'speedups':
        publish(SPEEDUP_SECTION, speedups_part(args), write=args.write)
    else:
        publish(SECTION, render(args, *measure(args)), write=args.write)


if __name__ == '__main__':
    run_main(main)
