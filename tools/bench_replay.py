"""The paper's KITTI table on the KITTI replay: trained small models and both baselines on the
replay test split (sequences 19-20), with 95% bootstrap intervals over tracklets.

    python tools/bench_replay.py [--classes car ped] [--rerun] [--write]

Each run is one ``tools/test.py`` process (one torch thread) on the checkpoints that the
training commands of docs/benchmarks.md leave in ``output/kitti_replay_models/<cfg>/<tag>/``;
its ``results.json`` is reused unless ``--rerun``. Rows:

- headline: the paper's protocol (``TEST.MOTION_MODEL none``: search at the previous box,
  every test tracklet);
- extra rows: the constant-velocity motion model, and the first-box-point filter (the test
  tracklets whose first box holds a replayed point: the same runs, restricted to them).

Differences are paired by tracklet (pcdet_sot/tracking/bootstrap.py). BEV plots of the worst
tracklets of PillarTrack go to docs/figures/replay_*.png. Prints the
``## KITTI replay: the paper's table (tools/bench_replay.py)`` section, and writes it into
docs/benchmarks.md with ``--write``.
"""
import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pcdet_sot.config import cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets.kitti import KittiTrackingDataset  # noqa: E402
from pcdet_sot.datasets.synthetic.replay import stale_replay_sequences  # noqa: E402
from pcdet_sot.tracking.bev_plot import plot_tracklet_bev  # noqa: E402
from pcdet_sot.tracking.bootstrap import bootstrap_interval, paired_difference  # noqa: E402
from pcdet_sot.tracking.evaluator import fallback_counts  # noqa: E402
from pcdet_sot.tracking.metrics import precision_auc, success_auc  # noqa: E402
from bench_report import add_write_flag, display_path, footer, publish  # noqa: E402
from tool_utils import run_main  # noqa: E402
from pcdet_sot.utils.box_utils import points_in_box  # noqa: E402

SECTION = "## KITTI replay: the paper's table (tools/bench_replay.py)"
CLASSES = {'car': 'Car', 'ped': 'Pedestrian'}
PAPER = {('Car', 'PillarTrack'): (74.2, 85.1), ('Car', 'SMAT'): (71.9, 82.4),
         ('Pedestrian', 'PillarTrack'): (59.7, 84.7), ('Pedestrian', 'SMAT'): (52.1, 81.5)}
TAG = 'r5k'
# name -> (config stem, extra_tag, --set overrides); '{c}' is the class key
MODELS = {'PillarTrack': ('pillartrack_small_{c}', TAG, []),
          'SMAT': ('smat_small_{c}', TAG, []),
          'PillarTrack, PFE': ('pillartrack_small_{c}', TAG + '_pfe', ['MODEL.VFE.NAME', 'PillarVFE'])}
ABLATION_CLASSES = ('car',)  # 'PillarTrack, PFE' is trained for these only
MOTION = {'paper': 'none', 'cv': 'constant_velocity'}
BASELINES = ('previous', 'constant_velocity')
EPOCH = 10


def cfg_path(stem, c):
    return REPO / 'cfgs' / 'kitti_replay_models' / f'{stem.format(c=c)}.yaml'


def run_plan(c):
    """``[(label, test.py args, results.json path)]`` of class ``c``."""
    plan = []
    for name, (stem, tag, sets) in MODELS.items():
        if name == 'PillarTrack, PFE' and c not in ABLATION_CLASSES:
            continue
        cfg = cfg_path(stem, c)
        run = REPO / 'output' / 'kitti_replay_models' / cfg.stem / tag
        ckpt = run / 'ckpt' / f'checkpoint_epoch_{EPOCH}.pth'
        for proto, motion in MOTION.items():
            if proto == 'cv' and name != 'PillarTrack':
                continue
            args = ['--cfg_file', str(cfg), '--ckpt', str(ckpt), '--extra_tag', tag, '--eval_tag', proto,
                    '--batch_size', '8', '--set', 'TEST.MOTION_MODEL', motion, *sets]
            plan.append(((name, proto), args, run / 'eval' / f'epoch_{EPOCH}' / 'test' / proto / 'results.json'))
    cfg = cfg_path(MODELS['PillarTrack'][0], c)
    for base in BASELINES:
        run = REPO / 'output' / 'kitti_replay_models' / cfg.stem / TAG
        args = ['--cfg_file', str(cfg), '--tracker', base, '--extra_tag', TAG, '--eval_tag', 'paper']
        plan.append(((f'{base} baseline', 'paper'), args,
                     run / 'eval' / f'baseline_{base}' / 'test' / 'paper' / 'results.json'))
    return plan


def evaluate(plan, rerun):
    records = {}
    for key, args, path in plan:
        if rerun or not path.is_file():
            env = dict(os.environ, OMP_NUM_THREADS='1')
            print('running:', ' '.join(['python tools/test.py'] + args), flush=True)
            subprocess.run([sys.executable, str(REPO / 'tools' / 'test.py'), *args], check=True, env=env, cwd=REPO)
        records[key] = json.loads(path.read_text())
    return records


def first_box_points(cfg_file, records):
    """``{tracklet: points in its first box}`` from the test scans."""
    data_cfg = cfg_from_yaml_file(cfg_file).DATA_CONFIG
    ds = KittiTrackingDataset(data_cfg, split='test')
    out = {}
    for r in records:
        if r['frame_index'] == 0:
            out[r['tracklet']] = int(points_in_box(ds.get_points(r['seq'], r['frame']), r['gt_box']).sum())
    return out, ds


def _fmt(x, ci):
    return f'{x:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]'


def _row(label, recs):
    ci = bootstrap_interval(recs)
    s, p = success_auc([r['iou'] for r in recs]), precision_auc([r['distance'] for r in recs])
    return f'| {label} | {ci["tracklets"]} | {len(recs)} | {_fmt(s, ci["success"])} | {_fmt(p, ci["precision"])} |'


def _by_tracklet(records):
    out = {}
    for r in records:
        out.setdefault(r['tracklet'], []).append(r)
    return out


def _diff_row(label, a, b):
    d = paired_difference(a, b)
    lo = d['success_interval'][0]
    return (f"| {label} | {d['tracklets']} | {d['success']:+.1f} [{d['success_interval'][0]:+.1f}, "
            f"{d['success_interval'][1]:+.1f}] | {d['precision']:+.1f} [{d['precision_interval'][0]:+.1f}, "
            f"{d['precision_interval'][1]:+.1f}] |"), lo


def worst_plots(category, records, ds, count=2):
    """BEV figures of the ``count`` worst PillarTrack tracklets (>= 20 frames), with the
    constant-velocity baseline beside it."""
    by_t = _by_tracklet(records[('PillarTrack', 'paper')])
    cv_t = _by_tracklet(records[('constant_velocity baseline', 'paper')])
    scored = sorted((success_auc([r['iou'] for r in rs]), t) for t, rs in by_t.items() if len(rs) >= 20)
    paths = []
    for score, t in scored[:count]:
        rs, cs = by_t[t], cv_t[t]
        scans = [ds.get_points(r['seq'], r['frame']) for r in rs]
        positions = sorted(set(np.linspace(0, len(rs) - 1, 4).round().astype(int).tolist()))
        path = REPO / 'docs' / 'figures' / f'replay_worst_{category.lower()}_{rs[0]["seq"]}_{rs[0]["obj_id"]}.png'
        plot_tracklet_bev(path, scans, [r['gt_box'] for r in rs],
                          {'PillarTrack': [r['pred_box'] for r in rs], 'constant velocity': [r['pred_box'] for r in cs]},
                          positions, title=f'{category} sequence {rs[0]["seq"]} object {rs[0]["obj_id"]}: '
                                           f'PillarTrack Success {score:.1f} ({len(rs)} frames)')
        paths.append((path, score, len(rs), rs))
    return paths


def class_section(c, records):
    category = CLASSES[c]
    counts, ds = first_box_points(cfg_path(MODELS['PillarTrack'][0], c), records[('PillarTrack', 'paper')])
    visible = {t for t, n in counts.items() if n > 0}
    lines = [f'### {category}', '', '| tracker (protocol) | tracklets | frames | Success [95% CI] | '
             'Precision [95% CI] |', '|---|---|---|---|---|']
    for (name, proto), recs in records.items():
        label = name + ('' if proto == 'paper' else ', constant_velocity motion model (extra row)')
        lines.append(_row(f'**{label}**' if (name, proto) == ('PillarTrack', 'paper') else label, recs))
    for key in (('PillarTrack', 'paper'), ('constant_velocity baseline', 'paper')):
        lines.append(_row(f'{key[0]}, first-box-point filter (extra row)',
                          [r for r in records[key] if r['tracklet'] in visible]))
    for name in ('PillarTrack', 'SMAT'):
        s, p = PAPER[(category, name)]
        lines.append(f'| the paper: {name} on real KITTI scans | | | {s} | {p} |')
    lines += ['', '| difference, paired by tracklet (paper protocol) | tracklets | Success [95% CI] | '
                  'Precision [95% CI] |', '|---|---|---|---|']
    pt = records[('PillarTrack', 'paper')]
    row, lo = _diff_row('PillarTrack - constant velocity baseline', pt, records[('constant_velocity baseline', 'paper')])
    lines.append(row)
    pt_success, paper_success = success_auc([r['iou'] for r in pt]), PAPER[(category, 'PillarTrack')][0]
    goals = [('PillarTrack beats the constant-velocity baseline by a lower 95% bound above +5 Success',
              lo > 5.0, f'lower bound {lo:+.1f}'),
             (f"PillarTrack reaches the paper's KITTI Success ({paper_success})", pt_success >= paper_success,
              f"{pt_success:.1f}")]
    lines.append(_diff_row('PillarTrack - SMAT', pt, records[('SMAT', 'paper')])[0])
    if ('PillarTrack, PFE', 'paper') in records:
        pfe = records[('PillarTrack, PFE', 'paper')]
        lines.append(_diff_row('PE-PFE - PFE (both [3, 1, 1, 1])', pt, pfe)[0])
        lines.append(_diff_row('[3, 1, 1, 1] - [3, 4, 6, 3] (both PFE: PillarTrack with PFE - SMAT)', pfe,
                               records[('SMAT', 'paper')])[0])
    lines += [''] + [f"- Goal: {text}: **{'met' if ok else 'NOT met'}** ({value})." for text, ok, value in goals]
    plots = worst_plots(category, records, ds)
    if plots:
        lines += ['', 'The worst PillarTrack tracklets (at least 20 frames), paper protocol:']
        for path, score, n, rs in plots:
            status = fallback_counts(rs)
            first_bad = next((r['frame_index'] for r in rs if r['iou'] < 0.1 and r['frame_index'] > 0), None)
            lines.append(f"- `{path.relative_to(REPO)}`: Success {score:.1f} over {n} frames, "
                         f"{counts.get(rs[0]['tracklet'], 0)} points in the first box, first frame with "
                         f"IoU < 0.1: {first_bad}; frame status counts {status}.")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--classes', nargs='+', default=list(CLASSES), choices=list(CLASSES))
    parser.add_argument('--rerun', action='store_true', help='evaluate again even where results.json exists')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    data_cfg = cfg_from_yaml_file(cfg_path(MODELS['PillarTrack'][0], 'car')).DATA_CONFIG
    root = (REPO / data_cfg.DATA_PATH).parent
    seqs = sorted({s for split in data_cfg.SPLITS.values() for s in split})
    stale = stale_replay_sequences(root, seqs)
    if stale:
        raise SystemExit(f'the replay data in {root} is not what tools/make_replay.py makes now: {stale}')
    stamp = json.loads((root / 'training' / 'replay' / '0019.json').read_text())
    lines = []
    for c in args.classes:
        lines += class_section(c, evaluate(run_plan(c), args.rerun)) + ['']
    lines += ['Checkpoints: `checkpoint_epoch_10.pth` of the training runs (5000 iterations of 8 pairs, LR 5e-4, '
              'x0.1 after epochs 7 and 9, one torch thread each, two at a time), no checkpoint selection:', '',
              '```bash', 'for cfg in pillartrack_small_car pillartrack_small_ped smat_small_car smat_small_ped; do',
              '  OMP_NUM_THREADS=1 python tools/train.py --cfg_file cfgs/kitti_replay_models/$cfg.yaml --epochs 10 \\',
              '      --max_iters_per_epoch 500 --workers 0 --extra_tag r5k --fix_random_seed \\',
              '      --set OPTIMIZATION.DECAY_STEP_LIST "[7,9]"', 'done',
              '# PE-PFE vs PFE: the same with --extra_tag r5k_pfe and MODEL.VFE.NAME PillarVFE after --set',
              '```', '']
    lines += [f"Data: `data/kitti_replay` made by `python tools/make_replay.py --kitti "
              f"../shared/data/kitti_tracking/training --calib ../shared/data/kitti_tracking/training/calib/0000.txt "
              f"--out data/kitti_replay --jobs 2` (replay version {stamp['replay_version']}, generator version "
              f"{stamp['generator_version']}, seed {stamp['seed']}; the real labels of all 21 sequences, calibration "
              f"0000 for every sequence, no oxts: scenery fixed relative to the sensor). Every number above: the "
              f"paper's numbers are on real scans, ours on replayed scans of the same labels.",
              '', footer(f"`{display_path(root)}`, replay version {stamp['replay_version']}")]
    publish(SECTION, '\n'.join(lines), write=args.write)


if __name__ == '__main__':
    run_main(main)
