"""Speed of the small models where the work is small and the time is overhead (issue 18).

    python tools/bench/bench_speed.py [--parts frame batch spells] [--write]

Each part writes its own section of docs/benchmarks.md (with ``--write``; printed in any case):

* **frame**: the small configs, batch 1, one torch thread, shipped (or random) weights,
  tracking the Van of the real scan ``velodyne/0000/000000.bin`` (fed every frame, so the
  template changes every step as in mode ``first_and_previous``): the reference path
  (``TEST.FAST_PATH False``: the model's modules one by one, as in its ``forward``) against the
  config's fast path (``DENSE_ENGINE: mixed``) and that with TorchScript graphs, interleaved in one process in blocks of frames per path (``--block``), median ms per
  frame end to end, and the largest box difference; then the same paths on the longest synthetic
  test tracklets of each config's class (``--frame_tracklets``), one tracklet per path in turn.
* **batch**: ``track_batch`` over 1, 2, 8, 32 and 128 objects of the real scan (its labelled
  objects, replicated), 2 threads: object-frames per second and the executed GFLOP/s as a
  share of this machine's fp32 GEMM rate (tools/bench/gemm_peak.py) at the same thread count;
  today's default (``BATCH_THREADS``: chunks on 2 threads) beside one chunk on 2 intra-op threads.
* **spells**: time of every frame of synthetic test tracklets for several checkpoints (shipped,
  random, after one short epoch of training, a float16 export), with and without denormals
  flushed (``TorchRunner.flushes_denormals``, on in every CPU runner): the slow spells of denormal floats.

Beside a busy core (goal 4): tools/bench/bench_contention.py.
"""
import argparse
import os
import random
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file  # noqa: E402
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner  # noqa: E402
from pcdet_sot.tracking.builder import build_model, build_processor  # noqa: E402
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch  # noqa: E402
from pcdet_sot.utils.threads import thread_settings  # noqa: E402

from bench_report import add_write_flag, load_stamp, publish, section  # noqa: E402
from fixtures import (CAR_CFG, CAR_CKPT, SCAN, SMALL, SYNTHETIC_DATA, real_scan, short_trained_model,  # noqa: E402
                      synthetic_tracklets, tracker_of)
from gemm_peak import gemm_throughput, onednn_fp32_throughput, percent_of_peak  # noqa: E402
from tool_utils import KITTI_TRAINING, run_main  # noqa: E402
from tracker_timing import StageTimer, config_options, eager_modules, run_child  # noqa: E402

PARTS = ('frame', 'batch', 'spells')
DENSE_MODULES = ('PVTv2Siamese', 'CrossFPN', 'SetPredictionHead')   # flop-counter keys of the traced graphs
SECTIONS = {part: f'## Small-model speed: {title} (tools/bench/bench_speed.py --parts {part})' for part, title in (
    ('frame', 'one object, one thread'), ('batch', 'many objects per scan'),
    ('spells', 'slow spells'))}


class AfterRunner(TorchRunner):
    """``options`` with denormals flushed or not (``flush``; process-wide: set again on every call)."""

    def __init__(self, model, options, flush=True):
        self.flushes_denormals = flush
        super().__init__(model, options)

    def predict(self, *args, **kwargs):
        torch.set_flush_denormal(self.flushes_denormals)
        return super().predict(*args, **kwargs)


# -------------------------------------------------------------------- frame
FRAME_PATHS = ('reference', 'today', 'torchscript')


def frame_runners(cfg, model):
    """The frame part's paths on ``model``: the reference, ``cfg``'s fast path, that with TorchScript graphs."""
    runners = {'reference': TorchRunner(model, FastPathOptions.reference())}
    for path, overrides in (('today', {}), ('torchscript', {'dense_engine': 'torchscript'})):
        runners[path] = AfterRunner(model, config_options(cfg, **overrides))
        runners[path].prepare((1,))   # as build_tracker does: no graph is built while tracking
    return runners


def time_real_scan(cfg, runners, points, box, args, rng):
    """Per path the times and boxes of tracking ``box`` on ``points`` fed every frame, in blocks of
    ``args.block`` frames per path in random order per round (after ``args.warmup`` untimed frames)."""
    trackers = {key: tracker_of(cfg, runner.given_model, runner) for key, runner in runners.items()}
    times, outs = {k: [] for k in trackers}, {k: [] for k in trackers}
    for key, tracker in trackers.items():   # warm-up, untimed
        tracker.init(points, box)
        for _ in range(args.warmup):
            tracker.track(points)
    for _ in range(max(1, args.frames // args.block)):
        order = list(trackers)
        rng.shuffle(order)
        for key in order:   # a block of frames per path: its own working set in cache, as one tracker has
            for _ in range(args.block):
                start = time.perf_counter()
                outs[key].append(trackers[key].track(points))
                times[key].append(time.perf_counter() - start)
    return times, outs


def time_tracklets(cfg, runners, tracklets, rng):
    """Per path the times and boxes of every frame after the first of each tracklet (``(scans,
    first box)``), tracked whole by each path in turn, in random order per tracklet."""
    times, outs = {k: [] for k in runners}, {k: [] for k in runners}
    for scans, box in tracklets:
        order = list(runners)
        rng.shuffle(order)
        for key in order:
            tracker = tracker_of(cfg, runners[key].given_model, runners[key])
            tracker.init(scans[0], box)
            for scan in scans[1:]:
                start = time.perf_counter()
                outs[key].append(tracker.track(scan))
                times[key].append(time.perf_counter() - start)
    return times, outs


def frame_row(name, weights, scans, times, outs):
    apart = {k: np.abs(np.stack(outs['reference']) - np.stack(outs[k])).max(axis=1) for k in FRAME_PATHS[1:]}
    diff = {k: f'{d.max():.1e} ({int((d > 0.01).sum())} > 1 cm)' for k, d in apart.items()}
    ref, today, script = (1000 * np.median(times[k]) for k in FRAME_PATHS)
    return (f"| {name} | {weights} | {scans} | {ref:.1f} | {today:.1f} | {ref / today:.2f}x | "
            f"{1000 / today:.0f} | {script:.1f} | {ref / script:.2f}x | {script / today:.2f}x | "
            f"{diff['today']} | {diff['torchscript']} |")


def frame_part(args):
    torch.set_num_threads(1)
    rows, rng = [], random.Random(0)
    data_path = SYNTHETIC_DATA
    for name, (cfg_file, ckpt) in SMALL.items():
        cfg = cfg_from_yaml_file(cfg_file)
        torch.manual_seed(0)
        model = build_model(cfg, ROOT_DIR / ckpt if ckpt else None, torch.device('cpu'))
        weights = 'shipped' if ckpt else 'random'
        runners = frame_runners(cfg, model)
        points, boxes, names = real_scan(cfg)
        rows.append(frame_row(name, weights, 'real, the Van',
                              *time_real_scan(cfg, runners, points, boxes[names.index('Van')], args, rng)))
        tracklets = synthetic_tracklets(args.frame_tracklets, data_path, cfg_file)
        times, outs = time_tracklets(cfg, runners, tracklets, rng)
        label = f"synthetic, {len(tracklets)} tracklet{'s' * (len(tracklets) != 1)} ({len(times['today'])} frames)"
        rows.append(frame_row(name, weights, label, times, outs))
    body = (f'Batch 1, 1 torch thread. *Real*: the Van of `velodyne/0000/000000.bin` fed every frame; per path '
            f'{args.warmup} warm-up frames, then {max(1, args.frames // args.block) * args.block} timed frames in '
            f'blocks of {args.block}, the three paths\' blocks interleaved (random order per round: a path runs '
            f'with its own weights and scan in cache, as a single tracker does, while drift of the machine\'s '
            f'speed falls on every path alike). *Synthetic*: the {args.frame_tracklets} longest test tracklets '
            f'of the config\'s class in the synthetic KITTI-format data (made by the tool when absent), each '
            f'tracked whole by each path in turn (random order per tracklet), every frame after the first timed. '
            f'Median ms per frame end to end (crop, pillarize, network, decode). *Reference*: '
            f'`TEST.FAST_PATH False` (the model\'s modules one by one, as in its `forward`); *today*: the config\'s `TEST.FAST_PATH` '
            f'(`DENSE_ENGINE: mixed`, as in every shipped config: at batch 1 the backbone and neck + head graphs '
            f'run by ONNX Runtime); *TorchScript graphs*: today with `TEST.FAST_PATH.DENSE_ENGINE torchscript` '
            f'(those graphs traced and frozen, the class default for configs without the key). Goal: 5 ms (200 FPS). '
            f'Box difference: the largest coordinate difference between that path\'s boxes and the reference\'s over '
            f'all frames, and how many frames differ by more than 1 cm, in closed loop (each path feeds its own box '
            f'back, so a rounding difference can grow, and where a foreground score is near the threshold, '
            f'rounding can flip it and the tracks part from there on; the per-call parity is what '
            f'tests/test_inference_stacking.py, test_inference_fast_path.py and test_ort_graphs.py assert). '
            f'{load_stamp()}.')
    return section(body, ['config', 'weights', 'scans', '>reference ms', '>today ms', '>speed-up', '>today FPS',
                          '>TorchScript graphs ms', '>speed-up', '>TorchScript / today', '>box difference, today',
                          '>box difference, TorchScript graphs'], rows,
                   f'{SCAN}; synthetic KITTI-format test split (data/synthetic_kitti)', f', {thread_settings()}')


# -------------------------------------------------------------------- batch
BATCH_CHILD = '''
import sys, time
sys.path.insert(0, {tools!r})
import bench_speed as b
b.batch_child(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
'''


BATCH_PATHS = {'today': {}, 'one_chunk': {'batch_threads': 1}, 'unfused': {}, 'ort': {'dense_engine': 'onnxruntime'}}


class UnfusedRunner(TorchRunner):
    fuses = False   # the dense graphs and the PFN product without oneDNN fusion (no key: TorchRunner.fuses)


def batch_child(path, num, rounds):
    """One ``track_batch`` timing in this (fresh) process: prints ``STEP_MS``, for today's paths
    ``GFLOP`` per step and, for ``one_chunk`` (``BATCH_THREADS`` 1: the stages run on this
    thread, so the timer sees them), ``DENSE_MS``. *reference*: ``TEST.FAST_PATH False``."""
    torch.set_num_threads(2)
    cfg = cfg_from_yaml_file(CAR_CFG)
    model = build_model(cfg, ROOT_DIR / CAR_CKPT, torch.device('cpu'))
    runner = TorchRunner(model, FastPathOptions.reference()) if path == 'reference' else \
        (UnfusedRunner if path == 'unfused' else TorchRunner)(model, config_options(cfg, **BATCH_PATHS[path]))
    points, boxes, _ = real_scan(cfg)
    processor = build_processor(cfg.DATA_CONFIG)
    trackers = [OnlineTracker(model, processor, runner=runner) for _ in range(num)]
    for i, t in enumerate(trackers):
        t.init(points, boxes[i % len(boxes)])
    scans = [points] * num
    for _ in range(2):
        track_batch(trackers, scans)
    if path != 'reference':
        with FlopCounterMode(display=False) as counter, eager_modules(runner):
            track_batch(trackers, scans)
        dense = sum(sum(v.values()) for k, v in counter.get_flop_counts().items() if k in DENSE_MODULES)
        print('GFLOP', counter.get_total_flops() / 1e9)
        print('DENSE_GFLOP', dense / 1e9)
    steps, dense_times = [], []
    runner.timer = StageTimer()
    for _ in range(rounds):
        runner.timer.frame.clear()
        start = time.perf_counter()
        track_batch(trackers, scans)
        steps.append(time.perf_counter() - start)
        dense_times.append(runner.timer.frame['backbone_2d'] + runner.timer.frame['neck_head'])
    print('STEP_MS', 1000 * float(np.median(steps)))
    if path == 'one_chunk':
        print('DENSE_MS', 1000 * float(np.median(dense_times)))


def batch_part(args):
    torch.set_num_threads(2)
    cfg = cfg_from_yaml_file(CAR_CFG)
    _, boxes, _ = real_scan(cfg)
    before_rate = gemm_throughput([2], dtypes=('float32',))[('float32', 2)]
    paths = ('reference', 'one_chunk', 'unfused', 'today', 'ort')
    runs = {num: {path: [] for path in paths} for num in args.objects}
    for repeat in range(args.batch_repeats):   # whole rounds over every N and path: a slow spell of the machine
        for num in args.objects:               # falls on one round of each, not on one path
            for path in (paths if (num + repeat) % 2 else paths[::-1]):
                runs[num][path].append(run_child(BATCH_CHILD, [path, str(num), str(args.batch_rounds)],
                                                 f'batch {path} {num}'))
    measured = {num: {path: {key: float(np.median([r[key] for r in results])) for key in results[0]}
                      for path, results in per_path.items()} for num, per_path in runs.items()}
    peak = max(before_rate, gemm_throughput([2], dtypes=('float32',))[('float32', 2)])   # the better of before and after, as bench_tracker
    onednn_peak = onednn_fp32_throughput(2)
    rows = []
    for num, results in measured.items():
        step = {path: results[path]['STEP_MS'] / 1000 for path in paths}
        rate = {path: results[path]['GFLOP'] / step[path] for path in paths[1:]}
        share = {path: percent_of_peak(f'{num} objects, {path}', rate[path], peak, 2) for path in paths[1:]}
        dense_s = results['one_chunk']['DENSE_MS'] / 1000
        dense_rate = results['one_chunk']['DENSE_GFLOP'] / dense_s
        dense = percent_of_peak(f'{num} objects, dense network', dense_rate, peak, 2)
        onednn = percent_of_peak(f'{num} objects, today', rate['today'], onednn_peak, 2, 'oneDNN fp32 GEMM peak')
        rows.append(f"| {num} | {1000 * step['reference']:.1f} | {num / step['reference']:.0f} | {1000 * step['one_chunk']:.1f} | "
                    f"{num / step['one_chunk']:.0f} | {share['one_chunk']:.0f} % | {1000 * dense_s:.1f} | "
                    f"{dense:.0f} % | {1000 * step['today']:.1f} | {num / step['today']:.0f} | "
                    f"{step['reference'] / step['today']:.2f}x | {step['one_chunk'] / step['today']:.2f}x | "
                    f"{rate['today']:.1f} | {share['today']:.0f} % | "
                    f"{onednn:.0f} % | {1000 * step['unfused']:.1f} | "
                    f"{step['unfused'] / step['today']:.2f}x | "
                    f"{1000 * step['ort']:.1f} | {num / step['ort']:.0f} | {share['ort']:.0f} % |")
    body = (f'`track_batch` of N trackers (the {len(boxes)} labelled objects of `velodyne/0000/000000.bin`, '
            f'replicated to N) on that scan, 2 torch threads, shipped small Car weights; median of '
            f'{args.batch_rounds} steps after 2 in a fresh process per path and N, and the median of '
            f'{args.batch_repeats} such processes, in rounds over every N and path (the order alternates). '
            f'*Reference*: `TEST.FAST_PATH False` (the modules one by one, one network call for all trackers). '
            f'*One chunk*: today\'s fast path with `BATCH_THREADS 1` (one network '
            f'call on 2 intra-op threads). *Today*: the config\'s `TEST.FAST_PATH` (`BATCH_THREADS` 0: the trackers '
            f'in 2 chunks that crop, run the network and update at once, one thread and one intra-op thread '
            f'each, from 2 objects; a single object on one of those threads; `DENSE_ENGINE: mixed`: the graphs of '
            f'1-2 maps / pairs run by ONNX Runtime, larger ones by TorchScript). Share of the GEMM rate: `torch.utils.flop_counter` flops of one step of '
            f'that path over its time, against the fp32 GEMM rate at 2 threads, {peak:.1f} GFLOP/s (the better '
            f'of its measurements before and after the paths, as tools/bench/bench_tracker.py). *Dense '
            f'network*: the backbone and neck + head graphs alone within the one-chunk step (their time, '
            f'their flops over it). *Unfused*: today with `TorchRunner.fuses` False (the dense '
            f'graphs and the PFN product without oneDNN fusion). *ORT graphs*: today with `TEST.FAST_PATH.DENSE_ENGINE onnxruntime` '
            f'(every batch size\'s graphs run by ONNX Runtime). '
            f'The GEMM rate is torch.matmul\'s (MKL); oneDNN, which runs the fused graphs\' Linear layers, '
            f'multiplies at {onednn_peak:.1f} GFLOP/s here (tools/bench/gemm_peak.py `onednn_fp32_throughput`), and '
            f'*today, of the oneDNN rate* holds today against that. '
            f'Goal: 40 % of the GEMM rate at {max(args.objects)} objects. {load_stamp()}.')
    return section(body, ['>objects', '>reference ms per step', '>reference object-frames / s', '>one chunk ms per step',
                          '>one chunk object-frames / s', '>one chunk, of the GEMM rate', '>dense network ms',
                          '>dense network, of the GEMM rate', '>today ms per step', '>today object-frames / s',
                          '>today vs reference', '>today vs one chunk', '>today executed GFLOP/s',
                          '>today, of the GEMM rate', '>today, of the oneDNN rate', '>unfused ms per step',
                          '>today vs unfused', '>ORT graphs ms per step', '>ORT graphs object-frames / s',
                          '>ORT graphs, of the GEMM rate'],
                   rows, SCAN, f', 2 torch threads, {os.environ.get("OMP_WAIT_POLICY", "unset")} wait policy')


# -------------------------------------------------------------------- spells
SHORT_TRAINING = 'short training'   # spell_checkpoints: the weights of short_trained_model


def spell_checkpoints(iters=200):
    """(label, config, checkpoint, or None for random weights, or SHORT_TRAINING)."""
    return [('shipped small Car', CAR_CFG, ROOT_DIR / CAR_CKPT),
            ('random weights (seed 0)', CAR_CFG, None),
            (f'after one short epoch ({iters} iterations from seed 0)', CAR_CFG, SHORT_TRAINING),
            ('KITTI-replay Ped, the shipped file', 'cfgs/kitti_replay_models/pillartrack_small_ped.yaml',
             ROOT_DIR / 'checkpoints' / 'kitti_replay' / 'pillartrack_small_ped.pth')]


def spells_part(args):
    torch.set_num_threads(1)
    tracklets = synthetic_tracklets(args.tracklets, SYNTHETIC_DATA)
    results = {}
    for label, cfg_file, ckpt in spell_checkpoints(args.short_epoch):
        cfg = cfg_from_yaml_file(cfg_file)
        torch.manual_seed(0)
        model = short_trained_model(cfg, args.short_epoch) if ckpt == SHORT_TRAINING else \
            build_model(cfg, ckpt, torch.device('cpu'))
        for flush in (False, True):
            runner = AfterRunner(model, config_options(cfg), flush)
            runner.prepare((1,))   # as build_tracker does: no graph is built while tracking
            times = []
            for scans, box in tracklets:
                tracker = tracker_of(cfg, model, runner)
                tracker.init(scans[0], box)
                for scan in scans[1:]:
                    start = time.perf_counter()
                    tracker.track(scan)
                    times.append(time.perf_counter() - start)
            results[label, flush] = 1000 * np.asarray(times)
    base = np.median(results[spell_checkpoints()[0][0], True])
    rows = []
    for (label, flush), ms in results.items():
        slow = int((ms > 1.5 * base).sum())
        rows.append(f"| {label} | {'on' if flush else 'off'} | {np.median(ms):.1f} | {np.percentile(ms, 99):.1f} | "
                    f"{ms.max():.1f} | {np.median(ms) / base:.2f}x | {slow} of {len(ms)} |")
    body = (f'Every frame of the {len(tracklets)} longest Car tracklets of the synthetic test split (generator '
            f'data made by the tool when absent), 1 torch thread, each checkpoint with '
            f'denormal flushing (`TorchRunner.flushes_denormals`, on in every CPU runner) off and on. '
            f'*Slow frames*: over 1.5x the median of the shipped '
            f'checkpoint with flushing on ({base:.1f} ms). {load_stamp()}.')
    return section(body, ['checkpoint', 'flush denormals', '>median ms', '>p99 ms', '>max ms',
                                   '>median / shipped', '>slow frames'], rows,
                   'synthetic KITTI-format test split (data/synthetic_kitti)', f', {thread_settings()}')


PART_FUNCS = {'frame': frame_part, 'batch': batch_part, 'spells': spells_part}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--parts', nargs='+', choices=PARTS, default=list(PARTS))
    parser.add_argument('--frames', type=int, default=200, help='timed frames per path of the frame part')
    parser.add_argument('--block', type=int, default=20,
                        help='frames per path per turn of the frame part (1: one frame each per round)')
    parser.add_argument('--warmup', type=int, default=20, help='untimed frames per path of the frame part')
    parser.add_argument('--objects', type=int, nargs='+', default=[1, 2, 8, 32, 128])
    parser.add_argument('--batch_rounds', type=int, default=10)
    parser.add_argument('--batch_repeats', type=int, default=3, help='processes per path and N of the batch part')
    parser.add_argument('--tracklets', type=int, default=6, help='synthetic Car tracklets of the spells part')
    parser.add_argument('--frame_tracklets', type=int, default=4,
                        help="synthetic tracklets of the config's class in the frame part")
    parser.add_argument('--short_epoch', type=int, default=200,
                        help='training iterations of the spells part\'s "one short epoch" checkpoint '
                             '(tools/demo.py trains epochs of 200)')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    if not (KITTI_TRAINING / 'velodyne' / '0000' / '000000.bin').exists():
        parser.error(f'the real scan is missing under {KITTI_TRAINING} (set PCDET_SOT_SHARED_DATA)')
    for part in args.parts:
        publish(SECTIONS[part], PART_FUNCS[part](args), write=args.write)


if __name__ == '__main__':
    run_main(main)
