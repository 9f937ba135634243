"""End-to-end tracking speed of two configs, batch 1, on a real KITTI frame, measured alternating.

    python tools/bench/bench_tracker.py [--configs A.yaml B.yaml] [--frames 30] [--warmup 5]
                                  [--threads 1 2] [--variants reference fast ...] [--write]

Each (config, variant) is an :class:`~pcdet_sot.tracking.online_tracker.OnlineTracker` started on the Van of
``velodyne/0000/000000.bin`` (frame 0 of sequence 0000 has no car) and fed that scan every frame: one frame =
template / search crop + pillarization + network + decode, as ``tracker.track(points)`` does it. After
``--warmup`` frames each, the trackers take turns, one frame each per round (in a new random order every
round), for ``--frames`` rounds; medians are reported. Per frame the stages are timed too (crop, pillarize,
VFE, scatter, backbone, neck, head with decode; "other" = collate, tensor conversion, tracker bookkeeping).

Variants (cumulative fast-path steps, see pcdet_sot/inference/runner.py): ``reference`` (no fast path;
``torch.inference_mode`` as every runner), ``+sparse_vfe``, ``+template_cache``, ``fast`` (the config's
default: + template and search stacked in one batch, + graphs of the dense modules by its ``DENSE_ENGINE``),
each on top of the config's ``TEST.FAST_PATH``, ``fast-stack_branches`` (fast with ``STACK_BRANCHES`` off: the
gain of that step alone, isolated), ``fast+ort_graphs`` (those graphs run by ONNX Runtime, ``DENSE_ENGINE:
onnxruntime``), ``fast+bf16``, ``fast+int8`` (int8 dynamic quantization of the Linear layers of backbone, neck
and head), ``onnx`` (ONNX Runtime, fixed pillar budget), and in template mode ``first`` (the template branch
once per tracklet) ``first:no_cache`` / ``first:fast``.

With ``--objects`` (default 1 8 32 128 with ``--small``): the multi-object table, ``track_batch`` of N trackers
at the largest thread count, per config and ``--batch_variants`` (tools/bench/tracker_batch.py), interleaved.

Also measured: GEMM throughput (fp32 the better of torch.matmul and ONNX Runtime, bf16 torch.matmul, an int8
dynamic-quantized nn.Linear; 1024 and 2048 square) at each thread count, so that each variant's executed FLOP/s (``torch.utils.flop_counter`` on one
frame, as tools/analysis/count_flops.py counts; an int8 Linear counts as the Linear it replaces) is a fraction
of what this machine's GEMM reaches. Weights are random (timing does not depend on them: the head finds no
foreground, so every frame runs the network and the box stays). The ``## Tracker speed
(tools/bench/bench_tracker.py)`` section is printed, and written into docs/benchmarks.md with ``--write``.

:func:`measure` runs it, :func:`tabulate` makes the tables, :func:`render` the section.
"""
import argparse
import copy
import io
import sys
from collections import Counter
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numpy as np  # noqa: E402
import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads, pcdet_sot/utils/threads.py)
import torch  # noqa: E402

from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.inference.onnx_export import INPUT_NAMES, ExportableTracker, export_onnx, onnx_feeds  # noqa: E402
from pcdet_sot.inference.onnx_runner import OnnxRunner  # noqa: E402
from pcdet_sot.inference.parity import jittered_samples, randomize_untrained_layers, runner_parity  # noqa: E402
from pcdet_sot.inference.runner import TorchRunner  # noqa: E402
from pcdet_sot.tracking.builder import build_model, build_processor  # noqa: E402
from pcdet_sot.tracking.online_tracker import OnlineTracker  # noqa: E402
from pcdet_sot.utils.cpu_features import emulated  # noqa: E402

from bench_report import add_write_flag, display_path, footer, load_stamp, other_runnable, publish  # noqa: E402
from gemm_peak import gemm_dtype, gemm_throughput, percent_of_peak  # noqa: E402
from tool_utils import KITTI_TRAINING, run_main  # noqa: E402
from tracker_batch import batch_part, measure_batches  # noqa: E402
from tracker_timing import Entry, StageTimer, config_options, executed_gflop, load_frame, run_block, sample_of, warm_up  # noqa: E402

SECTION = '## Tracker speed (tools/bench/bench_tracker.py)'
SMALL_SECTION = '## Tracker speed, the small configs (tools/bench/bench_tracker.py --small)'
DEFAULT_CONFIGS = ('cfgs/kitti_models/pillartrack_car.yaml', 'cfgs/kitti_models/smat_car.yaml')
SMALL_CONFIGS = ('cfgs/synthetic_models/pillartrack_small_car.yaml', 'cfgs/synthetic_models/smat_small_car.yaml')
FP, FIRST = 'first_and_previous', 'first'
OFF = dict(sparse_vfe=False, cache_template=False, stack_branches=False, dense_engine='eager')
VARIANTS = {  # name: (backend, FastPathOptions overrides, template mode)
    'reference': ('torch', OFF, FP),
    '+sparse_vfe': ('torch', dict(OFF, sparse_vfe=True), FP),
    '+template_cache': ('torch', dict(stack_branches=False, dense_engine='eager'), FP),
    'fast': ('torch', {}, FP),
    'fast-stack_branches': ('torch', dict(stack_branches=False), FP),   # STACK_BRANCHES' own row (issue 31)
    'fast+ort_graphs': ('torch', dict(dense_engine='onnxruntime'), FP),
    'fast+bf16': ('torch', dict(precision='bf16'), FP),
    'fast+int8': ('torch', dict(precision='int8'), FP),
    'onnx': ('onnx', None, FP),
    'first:no_cache': ('torch', dict(cache_template=False), FIRST),
    'first:fast': ('torch', {}, FIRST),
}
BATCH_VARIANTS = ('fast', 'fast+ort_graphs')   # the multi-object table's
STAGES = ('crop', 'pillarize', 'vfe', 'map_to_bev', 'backbone_2d', 'neck', 'head', 'neck_head', 'network', 'other')
STAGE_TITLES = ('crop', 'pillarize', 'VFE', 'scatter', 'backbone', 'neck', 'head + decode',
                'neck + head (graph) + decode', 'ORT network', 'other')


def emulated_here(variant):
    """Why ``variant`` would run an emulated precision on this CPU (None: it runs natively)."""
    overrides = VARIANTS[variant][1] or {}
    return emulated(overrides['precision']) if 'precision' in overrides else None


def build_entries(configs, variants, threads, points_box_of, timer, device, onnx_cache):
    entries = []
    for cfg_file, (cfg, model, processor) in configs.items():
        points, box = points_box_of[cfg_file]
        for name in variants:
            backend, overrides, mode = VARIANTS[name]
            if backend == 'onnx':
                if cfg_file not in onnx_cache:
                    buffer = io.BytesIO()
                    export_onnx(model, cfg.DATA_CONFIG, buffer)
                    onnx_cache[cfg_file] = buffer.getvalue()
                runner = OnnxRunner(onnx_cache[cfg_file], num_threads=threads, spinning=False)
                wrapper = ExportableTracker(model)

                def flop_fn(tracker, budget=runner.pillar_budget, wrapper=wrapper):
                    feeds = onnx_feeds(sample_of(tracker, points), budget)
                    with torch.no_grad():
                        wrapper(*(torch.as_tensor(feeds[k]) for k in INPUT_NAMES))
            else:
                runner = TorchRunner(model, config_options(cfg, **overrides), device=device, allow_emulated=True)
                flop_fn = None
            runner.timer = timer
            tracker = OnlineTracker(model, processor, mode, runner=runner)
            tracker.init(points, box)
            entries.append(Entry(cfg_file, name, tracker, runner, flop_fn))
    return entries


def parity_table(configs, variants, points_box_of, count):
    """Per config and variant the max output differences to the model's own forward, on
    ``count`` pairs of the frame, with a copy of the model whose zero-initialised output layers
    are filled with noise (else every box is a cell centre and nothing can differ)."""
    lines = ['| config | variant | max abs d centre (m) | d heading (rad) | d score | has_foreground agrees |',
             '|---|---|---|---|---|---|']
    for cfg_file, (cfg, model, processor) in configs.items():
        twin = randomize_untrained_layers(copy.deepcopy(model), seed=0)
        samples = jittered_samples(processor, *points_box_of[cfg_file], count)
        for name in variants:
            backend, overrides, mode = VARIANTS[name]
            if name == 'reference' or mode != FP:  # template modes change no single network call
                continue
            if backend == 'onnx':
                buffer = io.BytesIO()
                export_onnx(twin, cfg.DATA_CONFIG, buffer)
                runner = OnnxRunner(buffer.getvalue())
            else:
                runner = TorchRunner(twin, config_options(cfg, **overrides), allow_emulated=True)
            d = runner_parity(twin, runner, samples)
            lines.append(f"| {short(cfg_file)} | {name} | {d['centre']:.1e} | {d['heading']:.1e} | {d['score']:.1e} | "
                         f"{100 * d['foreground_agree']:.0f}% |")
    return '\n'.join(lines)


def profile_table(entry, points, frames, rows=12):
    """The ops with the most self CPU time over ``frames`` frames of one entry (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(frames):
            entry.tracker.track(points)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    lines = ['| op | self CPU | calls / frame |', '|---|---|---|']
    lines += [f'| `{e.key}` | {100 * e.self_cpu_time_total / total:.1f}% | {e.count / frames:.0f} |' for e in events[:rows]]
    return '\n'.join(lines)


def short(cfg_file):
    return Path(cfg_file).stem


def goal_bounds(a, b, gflops, gemm, threads, ms):
    """What the measured work and GEMM peaks allow at ``threads``: the GFLOP ratio of the two
    configs and the share of each GEMM peak that 30 FPS of ``a`` would need."""
    reached = [100 * gflops[k] / (ms[k] / 1e3) / gemm[(gemm_dtype(k[1]), threads)] for k in ms]
    ref = 'reference' if (a, 'reference') in gflops else next(v for (c, v) in gflops if c == a and (b, v) in gflops)
    work_a, work_b = gflops[(a, ref)], gflops[(b, ref)]
    need = 30 * work_a
    peaks = ', '.join(f"{100 * need / gemm[(dt, threads)]:.0f}% of the {name} peak"
                      for dt, name in (('float32', 'fp32'), ('bfloat16', 'bf16'), ('int8', 'int8'))
                      if (dt, threads) in gemm)
    return (f'Work ({ref}, {threads} thread(s)): {short(a)} {work_a:.2f} GFLOP per frame, {short(b)} {work_b:.2f}, '
            f'a GFLOP ratio of {work_b / work_a:.2f}x. 30 FPS of {short(a)} means {need:.0f} GFLOP/s sustained '
            f'over the whole network: {peaks} (the GEMM table above), against {min(reached):.0f}-'
            f'{max(reached):.0f}% of their own peak reached by the variants at {threads} thread(s).')


def block_tables(entries, gemm, threads, gflops, device):
    ms = {(e.config, e.variant): 1e3 * float(np.median(e.times)) for e in entries}
    lines = ['| config | variant | template mode | ms / frame | FPS | speed-up vs reference | '
             'GFLOP / frame | GFLOP/s | % of GEMM peak |', '|---|---|---|---|---|---|---|---|---|']
    for e in entries:
        t = ms[(e.config, e.variant)]
        ref = ms.get((e.config, 'reference'))
        gf = gflops[(e.config, e.variant)]
        dtype = gemm_dtype(e.variant)
        rate = gf / (t / 1e3)
        share = percent_of_peak(f'{short(e.config)} {e.variant}', rate, gemm[(dtype, threads)], threads,
                                f'{dtype} GEMM peak')
        lines.append(f"| {short(e.config)} | {e.variant} | {VARIANTS[e.variant][2]} | {t:.1f} | {1e3 / t:.1f} | "
                     f"{ref / t:.2f}x | {gf:.2f} | {rate:.1f} | {share:.0f}% |" if ref else
                     f"| {short(e.config)} | {e.variant} | {VARIANTS[e.variant][2]} | {t:.1f} | {1e3 / t:.1f} | - | "
                     f"{gf:.2f} | {rate:.1f} | {share:.0f}% |")
    cfgs = list(dict.fromkeys(e.config for e in entries))
    ratio_lines = []
    if len(cfgs) == 2:
        a, b = cfgs
        for v in dict.fromkeys(e.variant for e in entries):
            if (a, v) in ms and (b, v) in ms:
                ratio_lines.append(f'{v}: {ms[(b, v)] / ms[(a, v)]:.2f}x '
                                   f'(GFLOP ratio {gflops[(b, v)] / gflops[(a, v)]:.2f}x)')
    stage_lines = []
    if device.type == 'cpu':
        stage_lines = ['| config | variant | ' + ' | '.join(STAGE_TITLES) + ' | total |',
                       '|---|---|' + '---|' * (len(STAGES) + 1)]
        for e in entries:
            med = [1e3 * float(np.median([s.get(k, 0.0) for s in e.stages])) for k in STAGES]
            stage_lines.append(f'| {short(e.config)} | {e.variant} | ' + ' | '.join(
                f'{v:.1f}' if v >= 0.05 else '-' for v in med) + f' | {ms[(e.config, e.variant)]:.1f} |')
    return '\n'.join(lines), ratio_lines, '\n'.join(stage_lines), ms


# ---------------------------------------------------------------------------------- measure
def measure(args, device, variants):
    """Run the benchmark; returns the raw measurements (no formatting)."""
    load_start = other_runnable()
    torch.manual_seed(0)
    configs, points_box_of = {}, {}
    for cfg_file in args.configs:
        cfg = cfg_from_yaml_file(cfg_file)
        configs[cfg_file] = (cfg, build_model(cfg, None, device), build_processor(cfg.DATA_CONFIG))
        points_box_of[cfg_file] = load_frame(args.root, cfg.DATA_CONFIG, args.seq, args.frame, args.object)
    points_of = {k: v[0] for k, v in points_box_of.items()}
    timer = StageTimer()
    for _, _, processor in configs.values():
        processor.crop_template = timer.wrap(processor.crop_template, 'crop')
        processor.search_window = timer.wrap(processor.search_window, 'crop')   # it makes the search crop
        processor.prepare_sample = timer.wrap(processor.prepare_sample, 'pillarize')

    gemm, blocks, profiles, onnx_cache = {}, {}, {}, {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        entries = build_entries(configs, variants, threads, points_box_of, timer, device, onnx_cache)
        warm_up(entries, points_of, args.warmup)
        gflops = {(e.config, e.variant): executed_gflop(e, points_of[e.config]) for e in entries}
        dtypes = tuple(dict.fromkeys(gemm_dtype(v) for v in variants))
        before = gemm_throughput([threads], dtypes=dtypes)
        run_block(entries, points_of, args.frames, timer)
        after = gemm_throughput([threads], dtypes=dtypes)
        gemm.update({k: max(before[k], after[k]) for k in before})
        torch.set_num_threads(threads)
        blocks[threads] = dict(entries=entries, gflops=gflops)
        if args.profile and threads == args.threads[0]:
            profiles = {e.variant: profile_table(e, points_of[e.config], args.profile) for e in entries
                        if e.config == args.configs[0] and e.variant in ('reference', 'fast')}
        for e in entries:
            e.release()
    batches = measure_batches(args, device, configs, {v: VARIANTS[v][1] for v in args.batch_variants}) \
        if args.objects else None
    parity = parity_table(configs, variants, points_box_of, args.parity_pairs) if args.parity_pairs else ''
    return dict(gemm=gemm, blocks=blocks, profiles=profiles, parity=parity, load=load_start,
                num_points=len(points_of[args.configs[0]]), batches=batches)


# ---------------------------------------------------------------------------------- tabulate
def tabulate(args, device, variants, measured):
    """The tables and result lines of the measurements (markdown strings)."""
    gemm = measured['gemm']
    blocks, summary = [], {}
    for threads, block in measured['blocks'].items():
        table, ratios, stages, ms = block_tables(block['entries'], gemm, threads, block['gflops'], device)
        statuses = Counter()
        for e in block['entries']:
            statuses.update(e.status)
        blocks.append((threads, table, ratios, stages, dict(statuses)))
        summary[threads] = ms
        print(f'--- {threads} thread(s)\n{table}\nPillarTrack / SMAT speed: {"; ".join(ratios)}\n{stages}\n')
    gemm_table = '\n'.join(['| threads | fp32 GFLOP/s | bf16 GFLOP/s | int8 GOP/s |', '|---|---|---|---|'] + [
        '| ' + ' | '.join([str(t)] + [f"{gemm[(dt, t)]:.0f}" if (dt, t) in gemm else 'not measured (no such variant run)'
                                      for dt in ('float32', 'bfloat16', 'int8')]) + ' |' for t in args.threads])
    a, b = args.configs
    goal_lines = []
    for threads, ms in summary.items():
        same = [v for v in variants if (a, v) in ms and (b, v) in ms]
        speed = max(ms[(b, v)] / ms[(a, v)] for v in same)
        best_ms, best = min((ms[(a, v)], v) for v in variants if (a, v) in ms and VARIANTS[v][2] == FP)
        goal_lines.append(f'- {threads} thread(s): {short(a)} / {short(b)} FPS ratio at most {speed:.2f}x over the '
                          f'variants (goal >= 1.45x); {short(a)} fastest in template mode {FP}: '
                          f'{1e3 / best_ms:.1f} FPS ({best}; goal >= 30 FPS)')
    top = max(args.threads)
    goal_lines.append('\n' + goal_bounds(a, b, measured['blocks'][top]['gflops'], gemm, top, summary[top]))
    return dict(blocks=blocks, gemm=gemm_table, goals='\n'.join(goal_lines))


# ---------------------------------------------------------------------------------- render
def left_out(args):
    """The sentence naming the default variants not run on this CPU, and why ('' if none)."""
    if not args.left_out:
        return ''
    return ' Not run here: ' + '; '.join(f'`{v}` ({why}; `TEST.FAST_PATH.PRECISION` refuses it on this CPU)'
                                         for v, why in args.left_out.items()) + '.'


def render(args, device, measured, tables):
    """The docs/benchmarks.md section: what was run, the tables, machine, environment, command."""
    a = args.configs[0]
    scan = f'`velodyne/{args.seq}/{args.frame:06d}.bin` of `{display_path(args.root)}` ({measured["num_points"]} points)'
    load = f'{load_stamp(measured["load"])}.'
    if measured['load'] > 0:
        load = (f'**The machine was loaded** (other jobs shared the cores): {load} Absolute numbers are noisy; '
                f'compare variants within one table (they were measured interleaved).')
    parts = [f"""`tools/bench/bench_tracker.py`: `OnlineTracker.track` on the scan {scan}
(reference box: its first {args.object}), batch 1, random weights, every frame
crop + pillarize + network + decode; {args.warmup} warm-up frames, then {args.frames} rounds in which
every (config, variant) tracks one frame in turn (random order per round): medians per frame. Variants
are cumulative fast-path steps (`TEST.FAST_PATH`, pcdet_sot/inference/runner.py): `reference`
(none but `torch.inference_mode`), `+sparse_vfe` (PFN on the valid points only), `+template_cache`, `fast`
(the config's default: + template and search stacked in one batch, + graphs of backbone and
neck + head by its `DENSE_ENGINE`: `mixed` in every shipped config, whose graphs of one object run in
ONNX Runtime, those of larger batches in TorchScript), `fast-stack_branches` (fast with template and
search as two calls: `STACK_BRANCHES` alone), `fast+ort_graphs` (those graphs run by ONNX Runtime:
`DENSE_ENGINE: onnxruntime`), `fast+bf16` / `fast+int8` (`PRECISION` bf16: autocast of the neck and
head; int8: dynamic quantization of the Linear layers of backbone, neck and head), `onnx` (ONNX
Runtime, fixed pillar budget, fp32, worker threads not spinning between runs); `first:*` use
template mode `first`, where the template branch runs once per tracklet with the cache. Each variant's
settings apply on top of its config's `TEST.FAST_PATH`.{left_out(args)}
GFLOP / frame: `torch.utils.flop_counter` on one frame of that variant (matmuls, convolutions,
attention, an int8 Linear as the Linear it replaces; the ONNX graph counted on its PyTorch twin);
% of GEMM peak: against the best square GEMM (fp32: the better of `torch.matmul` and an ONNX
Runtime MatMul, whose kernels the ORT graphs use; bf16 for bf16 variants; for int8 variants an
int8 dynamic-quantized `nn.Linear`) at the same thread count.

{load}

GEMM throughput (fp32 the better of `torch.matmul` and ONNX Runtime, bf16 `torch.matmul`, and an
int8 dynamic-quantized `nn.Linear` on fp32 rows, median of 7, best of 1024 / 2048 square, the better of the measurements just before and
just after each thread count's block):

{tables['gemm']}
"""]
    for threads, table, ratios, stages, statuses in tables['blocks']:
        parts.append(f"""### {threads} thread(s)

{table}

{short(a)} / {short(args.configs[1])} speed (FPS ratio): {'; '.join(ratios)}. Frame status counts: {statuses}.

Median ms per stage and frame:

{stages}
""")
    for name, prof in measured['profiles'].items():
        parts.append(f"""torch.profiler, {short(a)} `{name}`, {args.threads[0]} thread(s), {args.profile} frames:
ops by self CPU time.

{prof}
""")
    if measured['parity']:
        parts.append(f"""Output differences to the model's own forward (fp32, `torch.no_grad`), per network call, on
{args.parity_pairs} pairs of the frame (search centre moved by up to 1 m), weights random with the zero-initialised
output layers filled with noise (`pcdet_sot.inference.parity`) so that upstream differences reach the boxes:

{measured['parity']}
""")
    if measured['batches']:
        parts.append(batch_part(args, measured['batches'], measured['gemm'][('float32', max(args.threads))], short))
    parts.append(f"""Goals (KITTI Car, batch 1, {device.type.upper()}):

{tables['goals']}

{footer(f'KITTI tracking {scan}', f', device {device}')}""")
    return '\n'.join(parts)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--configs', nargs=2, default=None,
                        help='PillarTrack and SMAT configs (default: the paper-size KITTI ones)')
    parser.add_argument('--small', action='store_true', help='the small synthetic configs, own section')
    parser.add_argument('--variants', nargs='+', default=None, choices=list(VARIANTS),
                        help='default: every variant but those of a precision this CPU would emulate')
    parser.add_argument('--frames', type=int, default=30, help='timed rounds (one frame per tracker each)')
    parser.add_argument('--warmup', type=int, default=5)
    parser.add_argument('--threads', type=int, nargs='+', default=[1, 2], help='torch / ORT intra-op threads')
    parser.add_argument('--device', default='cpu')
    parser.add_argument('--root', type=Path, default=KITTI_TRAINING, help='KITTI tracking training folder')
    parser.add_argument('--seq', default='0000')
    parser.add_argument('--frame', type=int, default=0)
    parser.add_argument('--object', default='Van', help='class of the tracked object (its first one in the frame)')
    parser.add_argument('--parity_pairs', type=int, default=8, help='pairs for the output-difference table (0: none)')
    parser.add_argument('--profile', type=int, default=3, help='torch.profiler frames: first config, reference, fast')
    parser.add_argument('--objects', type=int, nargs='*', default=None,
                        help='trackers per track_batch step of the multi-object table, at the largest thread count '
                             '(default: 1 8 32 128 with --small, none otherwise)')
    parser.add_argument('--batch_variants', nargs='+', default=list(BATCH_VARIANTS), choices=list(VARIANTS))
    parser.add_argument('--batch_rounds', type=int, default=5, help='timed steps per entry of the multi-object table')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    if args.small and args.configs is not None:
        parser.error('--small names its configs: give --configs or --small, not both')
    args.configs = list(SMALL_CONFIGS if args.small else args.configs or DEFAULT_CONFIGS)
    args.left_out = {}
    if args.variants is None:
        why = {v: emulated_here(v) for v in VARIANTS} if args.device == 'cpu' else {}
        args.left_out = {v: reason for v, reason in why.items() if reason}
        args.variants = [v for v in VARIANTS if v not in args.left_out]
    if args.objects is None:
        args.objects = [1, 8, 32, 128] if args.small else []
    if any(VARIANTS[v][0] != 'torch' or VARIANTS[v][2] != FP for v in args.batch_variants):
        parser.error('--batch_variants: the torch runner variants of template mode first_and_previous only')
    return args


def main(argv=None):
    args = parse_args(argv)
    device = torch.device(args.device)
    variants = [v for v in args.variants if not (device.type != 'cpu' and VARIANTS[v][0] == 'onnx')]
    measured = measure(args, device, variants)
    tables = tabulate(args, device, variants, measured)
    print(measured['parity'])
    publish(SMALL_SECTION if args.small else SECTION, render(args, device, measured, tables), write=args.write)


if __name__ == '__main__':
    run_main(main)
