"""The multi-object table of tools/bench/bench_tracker.py (``--objects``): ``track_batch`` of N trackers
on one scan (its labelled objects, replicated to N), per config and fast-path variant, the steps
of every (config, variant, N) interleaved in one process in a new random order every round;
object-frames per second and the executed GFLOP/s (``torch.utils.flop_counter`` on one step with
the modules run eagerly on one thread, :func:`tracker_timing.eager_modules`) as a share of the
fp32 GEMM rate that bench_tracker measured at the same thread count.
"""
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from pcdet_sot.inference.runner import TorchRunner
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

from gemm_peak import percent_of_peak
from tracker_timing import config_options, eager_modules, frame_objects


class BatchEntry:
    """The trackers of one (config, variant, number of objects) and their step times."""

    def __init__(self, config, variant, trackers):
        self.config, self.variant, self.trackers = config, variant, trackers
        self.runner = trackers[0].runner
        self.times = []

    @property
    def objects(self):
        return len(self.trackers)

    def step(self, points):
        return track_batch(self.trackers, [points] * len(self.trackers))


def batch_entries(configs, variants, objects, points, boxes, device):
    """``configs``: {cfg file: (cfg, model, processor)}; ``variants``: {name: FastPathOptions
    overrides on top of the config's TEST.FAST_PATH}; ``objects``: the numbers of trackers; the
    trackers start at ``boxes`` (M, 7) in turn. One runner per (config, variant) serves every N,
    its graphs built beforehand (as build_tracker does for batch 1)."""
    entries = []
    for cfg_file, (cfg, model, processor) in configs.items():
        for name, overrides in variants.items():
            runner = TorchRunner(model, config_options(cfg, **overrides), device=device)
            runner.prepare(tuple(objects))
            for num in objects:
                trackers = [OnlineTracker(model, processor, runner=runner) for _ in range(num)]
                for i, tracker in enumerate(trackers):
                    tracker.init(points, boxes[i % len(boxes)])
                entries.append(BatchEntry(cfg_file, name, trackers))
    return entries


def step_gflop(entry, points):
    """GFLOP executed by one step of the entry (its trackers advance by that step)."""
    with FlopCounterMode(display=False) as counter, eager_modules(entry.runner):
        entry.step(points)
    return counter.get_total_flops() / 1e9


def run_batches(entries, points, rounds, warmup, seed=0):
    """``warmup`` untimed steps per entry, then ``rounds`` rounds of one timed step per entry."""
    for entry in entries:
        for _ in range(warmup):
            entry.step(points)
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        for i in rng.permutation(len(entries)):
            start = time.perf_counter()
            entries[i].step(points)
            entries[i].times.append(time.perf_counter() - start)


def batch_table(entries, gflops, gemm_rate, threads, short):
    """Markdown rows per (config, N, variant): median ms per step, object-frames / s, GFLOP per
    step, executed GFLOP/s and its share of ``gemm_rate`` (GFLOP/s, the fp32 GEMM rate at
    ``threads``); ``short``: config labels."""
    lines = ['| config | objects | variant | ms per step | object-frames / s | GFLOP / step | GFLOP/s | '
             '% of GEMM peak |', '|---|---:|---|---:|---:|---:|---:|---:|']
    for e in sorted(entries, key=lambda e: (e.config, e.objects)):
        ms = 1000 * float(np.median(e.times))
        rate = gflops[id(e)] / (ms / 1000)
        share = percent_of_peak(f'{short(e.config)} {e.variant}, {e.objects} objects', rate, gemm_rate, threads)
        lines.append(f'| {short(e.config)} | {e.objects} | {e.variant} | {ms:.1f} | {1000 * e.objects / ms:.0f} | '
                     f'{gflops[id(e)]:.2f} | {rate:.1f} | {share:.0f}% |')
    return '\n'.join(lines)


def measure_batches(args, device, configs, variants):
    """bench_tracker's multi-object measurements at its largest thread count: ``{'entries',
    'gflops', 'boxes'}`` (``args.objects``, ``args.batch_rounds``, the scan of ``args.root`` /
    ``args.seq`` / ``args.frame``; ``variants``: {name: FastPathOptions overrides})."""
    torch.set_num_threads(max(args.threads))
    points, boxes, _ = frame_objects(args.root, configs[args.configs[0]][0].DATA_CONFIG, args.seq, args.frame)
    entries = batch_entries(configs, variants, args.objects, points, boxes, device)
    run_batches(entries, points, 0, 2)   # warm-up, then the flops of one step each
    gflops = {id(e): step_gflop(e, points) for e in entries}
    run_batches(entries, points, args.batch_rounds, 0)
    return dict(entries=entries, gflops=gflops, boxes=len(boxes))


def batch_part(args, batches, gemm_rate, short):
    """The multi-object part of bench_tracker's section."""
    table = batch_table(batches['entries'], batches['gflops'], gemm_rate, max(args.threads), short)
    return f"""### Many objects per scan ({max(args.threads)} threads)

`track_batch` of N trackers on the same scan (its {batches['boxes']} labelled objects, replicated to N),
random weights, each variant on its config's `TEST.FAST_PATH`; per (config, variant, N) 2 warm-up
steps, one step counted by `torch.utils.flop_counter` (the modules run eagerly on one thread), then
{args.batch_rounds} rounds in which every entry takes one step in turn (random order per round): median ms per
step. % of GEMM peak: the executed GFLOP/s against the fp32 GEMM rate of the {max(args.threads)}-thread block
above ({gemm_rate:.0f} GFLOP/s).

{table}
"""
