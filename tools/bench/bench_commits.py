"""Tracker speed of this checkout against an older commit's code, measured in the same run.

    python tools/bench/bench_commits.py [--against 719f24b] [--threads 1 2] [--rounds 10] [--frames 20] [--write]

The commit's tree is extracted once (``git archive``) into ``output/worktrees/<commit>``. Per thread
count, two long-lived workers (tools/bench/commit_worker.py), same environment (``OMP_NUM_THREADS``,
``OMP_WAIT_POLICY=PASSIVE``), import pcdet_sot one from that tree, one from this checkout (checked by
``pcdet_sot.__file__``) and build trackers by ``pcdet_sot.build_tracker`` from their own tree's config
and weights: the shipped small Car (each side's own file: this checkout's needs a search frame 719f24b
lacks) at one object (``track``) and 128 per scan (``track_batch``), the synthetic small Car at both (one
file: the small configs' parity, and the code apart from the replay Car's weights), the paper-size ``pillartrack_car`` / ``smat_car`` at batch 1 on
random weights (seed 0, one file in ``output/bench_commits/``). Every frame is the same scan (the real
``velodyne/0000/000000.bin``, its first Van, as bench_tracker; else fixtures.py's synthetic tracklet).
``--rounds`` rounds of one ``--frames`` block per (entry, side), in a new random order each round; now /
then of the median frame time, 95 % bootstrap interval over rounds (within noise when it holds 1). Parity:
both sides' fresh trackers start at the same jittered boxes, one step: boxes and scores within :data:`BOUND`.
"""
import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import numpy as np  # noqa: E402
import pcdet_sot  # noqa: E402, F401  (first: the OpenMP wait policy before torch loads)

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file, set_experiment_names  # noqa: E402
from pcdet_sot.inference.parity import box_differences  # noqa: E402

from bench_report import add_write_flag, display_path, footer, publish  # noqa: E402
from commit_worker import Worker  # noqa: E402
from tool_utils import KITTI_TRAINING, run_main  # noqa: E402
from tracker_timing import frame_objects  # noqa: E402

AGAINST = '719f24b'
SIDES = ('then', 'now')
SMALL_CAR = ('cfgs/kitti_replay_models/pillartrack_small_car.yaml',
             'checkpoints/kitti_replay/pillartrack_small_car.pth')
SYNTHETIC_CAR = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
SYNTHETIC_CKPT = 'checkpoints/synthetic/pillartrack_small_car.pth'
PAPER = ('cfgs/kitti_models/pillartrack_car.yaml', 'cfgs/kitti_models/smat_car.yaml')
BOUND = {'centre': 1e-5, 'heading': 3e-5, 'score': 1e-6}   # m, rad: the fast path's, tests/test_inference_fast_path.py
OUT = ROOT_DIR / 'output' / 'bench_commits'


def heading(commit=AGAINST):
    """The section of a run against ``commit``."""
    return f'## Speed against {commit} (tools/bench/bench_commits.py)'


SECTION = heading()   # the section of the default --against


def materialise(commit):
    """``(tree, full sha)``: the commit's files under output/worktrees/<commit>, extracted once."""
    sha = subprocess.run(['git', 'rev-parse', '--verify', f'{commit}^{{commit}}'], cwd=ROOT_DIR, check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = ROOT_DIR / 'output' / 'worktrees' / commit
    if (tree / '.commit').is_file() and (tree / '.commit').read_text().strip() == sha:
        return tree, sha
    tree.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=tree.parent, prefix=f'.{commit}.'))
    archive = subprocess.run(['git', 'archive', sha], cwd=ROOT_DIR, check=True, capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(tmp)], input=archive, check=True)
    (tmp / '.commit').write_text(sha + '\n')
    if tree.exists():
        shutil.rmtree(tree)
    tmp.rename(tree)
    return tree, sha


def random_weights(cfg_file, path, randomize, seed=0):
    """Write a checkpoint of ``cfg_file``'s network with torch seed ``seed`` (and, with
    ``randomize``, its zero output layers filled with noise); returns ``path``."""
    import torch
    from pcdet_sot.inference.parity import randomize_untrained_layers
    from pcdet_sot.tracking.builder import build_model
    from pcdet_sot.utils.checkpoint import checkpoint_state, model_identity, save_checkpoint

    cfg = set_experiment_names(cfg_from_yaml_file(cfg_file), cfg_file)
    torch.manual_seed(seed)
    model = build_model(cfg, None, torch.device('cpu'))
    if randomize:
        randomize_untrained_layers(model, seed=seed)
    save_checkpoint(checkpoint_state(model, identity=model_identity(cfg)), path)
    return str(path)


def default_entries(objects=128):
    """The measured entries: the shipped small Car at 1 and ``objects`` objects, the paper-size
    configs at batch 1 (random weights in output/bench_commits/); the replay Car's file is each side's own
    (relative: read in its tree), the synthetic Car (one file, at 1 and ``objects`` objects) is the
    small configs' parity witness and separates the code from the replay Car's weights."""
    entries = [dict(name=f'small/{n}', cfg=SMALL_CAR[0], ckpt=SMALL_CAR[1], objects=n, parity=False)
               for n in (1, objects)]
    entries += [dict(name=f'synthetic/{n}', cfg=SYNTHETIC_CAR, ckpt=str(ROOT_DIR / SYNTHETIC_CKPT), objects=n)
                for n in (1, objects)]
    for cfg in PAPER:
        stem = Path(cfg).stem
        entries.append(dict(name=f'{stem}/1', cfg=cfg, objects=1,
                            ckpt=random_weights(cfg, OUT / f'{stem}_seed0.pth', False),
                            parity_ckpt=random_weights(cfg, OUT / f'{stem}_seed0_noisy.pth', True)))
    return entries


def scan_file(path):
    """``(path, description)``: the scan, its labelled boxes and the one object's box, saved as .npz."""
    cfg = cfg_from_yaml_file(ROOT_DIR / SMALL_CAR[0])
    if (KITTI_TRAINING / 'velodyne' / '0000' / '000000.bin').exists():
        points, boxes, names = frame_objects(KITTI_TRAINING, cfg.DATA_CONFIG, '0000', 0)
        box = boxes[names.index('Van')]
        what = (f'KITTI tracking `velodyne/0000/000000.bin` of `{display_path(KITTI_TRAINING)}` ({len(points)} points; '
                f'one object: its first Van; the batch: its {len(boxes)} labelled objects in turn)')
    else:
        from fixtures import SYNTHETIC_DATA, synthetic_tracklets
        (scans, box), = synthetic_tracklets(1, SYNTHETIC_DATA)
        points, boxes = scans[0], np.asarray(box)[None]
        what = f'the first scan of the longest synthetic test tracklet ({len(points)} points; ../shared/data absent)'
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, points=points, boxes=np.asarray(boxes, np.float32), box=np.asarray(box, np.float32))
    return str(path), what


def parity_boxes(scan, entry, count, seed=0):
    """The start boxes of a parity step: ``count`` jittered copies of the one object's box (one
    object), or the labelled boxes replicated to the entry's objects, each moved by up to 0.5 m."""
    data = np.load(scan)
    rng = np.random.default_rng(seed)
    base = data['box'][None].repeat(count, 0) if entry['objects'] == 1 else \
        data['boxes'][np.arange(entry['objects']) % len(data['boxes'])]
    base = base.astype(np.float64)
    base[:, :2] += rng.uniform(-0.5, 0.5, (len(base), 2))
    return base.tolist()


def parity_of(replies):
    """Max differences of the two sides' parity replies and whether they are within :data:`BOUND`."""
    a, b = (replies[side] for side in SIDES)
    scores = [None if None in r['scores'] else r['scores'] for r in (a, b)]
    diff = box_differences(a['boxes'], b['boxes'], *scores)
    diff['status_agree'] = a['status'] == b['status']
    diff['ok'] = diff['status_agree'] and all(diff.get(k, 0.0) <= bound for k, bound in BOUND.items())
    return diff


def ratio_interval(then, now, reps=2000, seed=0):
    """now / then of the median frame time and its 95 % bootstrap interval over rounds (lists of
    per-round arrays, resampled by round)."""
    ratio = float(np.median(np.concatenate(now)) / np.median(np.concatenate(then)))
    draws = [np.median(np.concatenate([now[i] for i in idx])) / np.median(np.concatenate([then[i] for i in idx]))
             for idx in np.random.default_rng(seed).integers(0, len(then), (reps, len(then)))]
    return ratio, tuple(float(q) for q in np.percentile(draws, [2.5, 97.5]))


def measure(trees, entries, scan, threads, rounds, frames, warmup, parity=8, hooks=None, seed=0, log_dir=OUT):
    """Per thread count, both sides' workers, their blocks interleaved: ``[row dict]``, one per
    (entry, threads). ``trees``: {side: tree}; ``hooks``: {side: [Python source]} run in that
    worker after its import (a test's perturbation)."""
    rows, rng = [], np.random.default_rng(seed)
    for count in threads:
        workers = {}
        try:
            for side in SIDES:
                workers[side] = Worker(side, trees[side], count, log_dir)
            for side in SIDES:   # both build at once; nothing is timed yet
                workers[side].send('setup', scan=scan, entries=entries, warmup=warmup, hooks=(hooks or {}).get(side))
            for side in SIDES:
                workers[side].read()
            times = {(e['name'], side): [] for e in entries for side in SIDES}
            blocks = list(times)
            for _ in range(rounds):
                for i in rng.permutation(len(blocks)):
                    reply = workers[blocks[i][1]].request('time', name=blocks[i][0], frames=frames)
                    times[blocks[i]].append(np.asarray(reply['times']))
            for e in entries:
                par = parity_of({s: workers[s].request('parity', name=e['name'], boxes=parity_boxes(scan, e, parity))
                                 for s in SIDES}) if parity and e.get('parity', True) else None
                got = {s: times[(e['name'], s)] for s in SIDES}
                ratio, interval = ratio_interval(got['then'], got['now'], seed=seed)
                rows.append(dict(config=str(Path(e['cfg']).relative_to('cfgs').with_suffix('')), objects=e['objects'],
                                 threads=count, ratio=ratio, interval=interval, parity=par,
                                 files={s: workers[s].hello['file'] for s in SIDES},
                                 ms={s: 1e3 * float(np.median(np.concatenate(got[s]))) for s in SIDES}))
        finally:
            for worker in workers.values():
                worker.close()
    return rows


def verdict(row):
    """results differ (parity broken), within noise (the interval holds 1), faster or slower."""
    if row['parity'] is not None and not row['parity']['ok']:
        return '**results differ** (not a speed-up)'
    lo, hi = row['interval']
    return 'within noise' if lo <= 1.0 <= hi else ('faster' if hi < 1.0 else '**slower**')


def table(rows, commit=AGAINST):
    """The markdown table of :func:`measure`'s rows."""
    lines = [f'| config | objects | threads | ms at {commit} (median) | ms now | now / then [95%] | verdict | '
             'boxes: max d centre (m) / d heading (rad) / d score |', '|---|---:|---:|---:|---:|---|---|---|']
    for r in rows:
        p = r['parity']
        agree = '-' if p is None else (f"{p['centre']:.1e} / {p['heading']:.1e} / {p.get('score', float('nan')):.1e}"
                                       + ('' if p['status_agree'] else ', statuses differ'))
        lines.append(f"| {r['config']} | {r['objects']} | {r['threads']} | {r['ms']['then']:.1f} | "
                     f"{r['ms']['now']:.1f} | {r['ratio']:.2f} [{r['interval'][0]:.2f}, {r['interval'][1]:.2f}] | "
                     f"{verdict(r)} | {agree} |")
    return '\n'.join(lines)


def render(args, rows, sha, what):
    """The docs/benchmarks.md section."""
    bound = ', '.join(f'{k} {v:.0e}' for k, v in BOUND.items())
    return f"""`tools/bench/bench_commits.py`: this checkout against the code at {args.against} (`{sha[:12]}`, by `git
archive` in `output/worktrees/{args.against}`), in the same run: per thread count two workers (`OMP_NUM_THREADS` =
threads, `OMP_WAIT_POLICY=PASSIVE`), each importing its own tree's pcdet_sot and building trackers by
`pcdet_sot.build_tracker` from its own tree's config: the shipped small Car (`{SMALL_CAR[0]}`; each
side's own `{SMALL_CAR[1]}`: this checkout's is trained for `SEARCH_FRAME_Z: previous_box`, which
{args.against} lacks, so no parity) at one object (`track`) and {args.objects} per scan (`track_batch`: ms per step);
the synthetic small Car at one object and {args.objects} (this checkout's `{SYNTHETIC_CKPT}` for both: the small
configs' parity, and the code's speed apart from the replay Car's weights); the paper-size `pillartrack_car` / `smat_car` at batch 1 on random weights (seed 0, one file). Scan: {what},
every frame. {args.warmup} warm-up frames, then {args.rounds} rounds in which each (entry, side) runs {args.frames} frames,
in a new random order per round. now / then: ratio of the median frame times, 95 % bootstrap interval over rounds; within
noise when it holds 1. Boxes: both sides' fresh trackers start at the same jittered boxes ({args.parity} for one
object) and take one step (paper-size: output layers filled with noise); results differ when a difference
exceeds the fast path's bound ({bound}, tests/test_inference_fast_path.py) or a status differs.

{table(rows, args.against)}

{footer(what)}"""


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--against', default=AGAINST, help='the commit to compare with (default %(default)s)')
    parser.add_argument('--threads', type=int, nargs='+', default=[1, 2])
    parser.add_argument('--rounds', type=int, default=10, help='timed blocks per (entry, side)')
    parser.add_argument('--frames', type=int, default=20, help='frames (steps) per block')
    parser.add_argument('--warmup', type=int, default=5, help='untimed frames per entry after it is built')
    parser.add_argument('--objects', type=int, default=128, help='trackers of the small Car batch entry')
    parser.add_argument('--parity', type=int, default=8, help='start boxes of the one-object parity step (0: none)')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    if args.rounds < 2:  # the interval resamples rounds
        parser.error('--rounds: at least 2')
    return args


def main(argv=None):
    args = parse_args(argv)
    tree, sha = materialise(args.against)
    scan, what = scan_file(OUT / 'scan.npz')
    rows = measure({'then': tree, 'now': ROOT_DIR}, default_entries(args.objects), scan, args.threads, args.rounds,
                   args.frames, args.warmup, args.parity)
    publish(heading(args.against), render(args, rows, sha, what), write=args.write)


if __name__ == '__main__':
    run_main(main)
