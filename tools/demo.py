"""The main job: synthetic KITTI-format data -> PillarTrack -> Success/Precision next to the baselines.

    python tools/demo.py

1. makes the synthetic sequences it reads in ``data/synthetic_kitti`` when they are absent
   (the test split; the train split too when it trains), and refuses stale ones (stamps);
2. per class (Car, Pedestrian) loads the checkpoint the repository ships in
   ``checkpoints/synthetic/`` (trained with tools/train.py, see docs/benchmarks.md), or, when
   there is none or with ``--train``, trains the small config for a short budget first;
3. tracks every test tracklet one-pass with the network and with the previous-box and
   constant-velocity baselines, and prints Success/Precision side by side;
4. saves bird's-eye-view PNGs of a few tracklets (points, ground truth, predictions) and a
   ``summary.json`` in ``output/demo/``.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file, set_experiment_names
from pcdet_sot.datasets import build_dataloader
from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.bev_plot import plot_tracklet_bev
from pcdet_sot.tracking.builder import build_model, tracker_factory
from pcdet_sot.utils import checkpoint as ckpt_utils
from pcdet_sot.utils.common_utils import create_logger, run_dir_of, set_random_seed
from pcdet_sot.utils.machine import environment
from make_synthetic import ensure_sequences, split_sequences
from tool_utils import run_main

CLASS_CFGS = {'Car': 'cfgs/synthetic_models/pillartrack_small_car.yaml',
              'Pedestrian': 'cfgs/synthetic_models/pillartrack_small_ped.yaml'}
SHIPPED = ROOT_DIR / 'checkpoints' / 'synthetic'
TRACKERS = ('PillarTrack', 'previous', 'constant_velocity')


def class_name(text):
    """``--classes`` in any case (``car``, ``PEDESTRIAN``) as the class name of :data:`CLASS_CFGS`."""
    return {name.lower(): name for name in CLASS_CFGS}.get(text.lower(), text)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--data_path', default='data/synthetic_kitti', help='holds training/ (the sequences used are made when absent)')
    parser.add_argument('--frames', type=int, default=100, help='frames per sequence when making the data')
    parser.add_argument('--classes', nargs='+', default=list(CLASS_CFGS), choices=list(CLASS_CFGS), type=class_name,
                        metavar='CLASS', help=f"the classes to track, any case (default: {' '.join(CLASS_CFGS)})")
    parser.add_argument('--train', action='store_true', help='train even when a shipped checkpoint exists')
    parser.add_argument('--epochs', type=int, default=4, help='short training budget (no shipped checkpoint)')
    parser.add_argument('--max_iters_per_epoch', type=int, default=200,
                        help='4 x 200 iterations of batch 8: about 2.5 min per class on 2 idle cores')
    parser.add_argument('--batch_size', type=int, default=8, help='tracklets advanced together when tracking')
    parser.add_argument('--max_tracklets', type=int, default=None, help='only the first N test tracklets')
    parser.add_argument('--num_plots', type=int, default=2, help='BEV figures per class')
    parser.add_argument('--output_dir', default='output/demo')
    return parser.parse_args(argv)


def protocol_of(cfg_file):
    """Which evaluation protocol ``cfg_file`` sets: its motion model and tracklet filter."""
    cfg = cfg_from_yaml_file(cfg_file)
    motion = cfg.get('TEST', {}).get('MOTION_MODEL', 'none')
    min_points = int(cfg.DATA_CONFIG.get('EVAL_MIN_FIRST_BOX_POINTS', 0))
    tracklets = 'every tracklet' if min_points == 0 else f'tracklets with >= {min_points} point(s) in the first box'
    paper = ' (the paper\'s protocol)' if motion == 'none' and min_points == 0 else \
        '; the paper\'s protocol is none / every tracklet: tools/bench/bench_accuracy.py'
    return f'motion model {motion}, {tracklets}{paper}'


def shipped_checkpoint(cfg_file):
    return SHIPPED / f'{Path(cfg_file).stem}.pth'


def train_short(cfg_file, data_path, args, output_dir, logger):
    """Train with tools/train.py for the demo budget; returns the exported weights."""
    root = output_dir / 'train'
    cmd = [sys.executable, str(ROOT_DIR / 'tools' / 'train.py'), '--cfg_file', cfg_file, '--epochs', str(args.epochs),
           '--max_iters_per_epoch', str(args.max_iters_per_epoch), '--fix_random_seed',
           '--extra_tag', 'demo', '--output_root', str(root),
           '--set', 'DATA_CONFIG.DATA_PATH', str(data_path / 'training')]
    logger.info('training: ' + ' '.join(cmd))
    subprocess.run(cmd, check=True)
    cfg = set_experiment_names(cfg_from_yaml_file(cfg_file), cfg_file)
    ckpt = ckpt_utils.find_latest_checkpoint(run_dir_of(cfg, 'demo', root) / 'ckpt')
    if ckpt is None:
        raise RuntimeError(f'training wrote no checkpoint under {root}')
    return ckpt


def evaluate_class(category, cfg_file, ckpt, data_path, args, logger):
    cfg = set_experiment_names(cfg_from_yaml_file(cfg_file), cfg_file)
    cfg.DATA_CONFIG.DATA_PATH = str(data_path / 'training')
    test_set, _, _ = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False, logger=logger)
    tracklets = test_set.tracklets[:args.max_tracklets] if args.max_tracklets else test_set.tracklets
    model = build_model(cfg, ckpt, logger=logger)
    makers = {'PillarTrack': tracker_factory(cfg, model, test_set.processor),
              'previous': tracker_factory(cfg, baseline='previous'),
              'constant_velocity': tracker_factory(cfg, baseline='constant_velocity')}
    results = {}
    for name, make in makers.items():
        t0 = time.time()
        records, summary, timing = evaluator.evaluate(make, test_set.frame_dataset, tracklets, class_names=[category],
                                                      batch_size=args.batch_size if name == 'PillarTrack' else 1,
                                                      tracker_name=name)
        results[name] = dict(records=records, summary=summary, seconds=time.time() - t0, fps=timing.get('fps'))
        logger.info(f"{category} {name}: Success {summary['classes'][category]['success']:.2f}, "
                    f"Precision {summary['classes'][category]['precision']:.2f} "
                    f"({len(tracklets)} tracklets, {time.time() - t0:.0f} s)")
    return test_set, tracklets, results


def save_plots(category, test_set, tracklets, results, out_dir, num_plots):
    """BEV figures of the ``num_plots`` longest test tracklets."""
    order = sorted(range(len(tracklets)), key=lambda i: (-len(tracklets[i]), i))[:num_plots]
    paths = []
    for i in order:
        t = tracklets[i]
        scans = [test_set.frame_dataset.get_points(t.seq, f) for f in t.frames]
        preds = {name: np.array([r['pred_box'] for r in res['records'] if r['tracklet'] == i])
                 for name, res in results.items()}
        positions = sorted(set(np.linspace(0, len(t) - 1, 4).round().astype(int).tolist()))
        path = out_dir / f'bev_{category.lower()}_{t.seq}_{t.obj_id}.png'
        plot_tracklet_bev(path, scans, t.boxes, preds, positions,
                          title=f'{category} sequence {t.seq} object {t.obj_id} ({len(t)} frames)')
        paths.append(path)
    return paths


def format_comparison(per_class):
    header = f"{'class':<12s}" + ''.join(f'{name:>22s}' for name in TRACKERS)
    lines = [header, f"{'':<12s}" + ''.join(f"{'Success / Precision':>22s}" for _ in TRACKERS), '-' * len(header)]
    for category, results in per_class.items():
        cells = []
        for name in TRACKERS:
            c = results[name]['summary']['classes'][category]
            cells.append(f"{c['success']:>13.1f} / {c['precision']:>5.1f}")
        lines.append(f'{category:<12s}' + ''.join(cells))
    return '\n'.join(lines)


def main(argv=None):
    args = parse_args(argv)
    set_random_seed(0)
    output_dir = (ROOT_DIR / args.output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    logger = create_logger(output_dir / 'demo_log.txt')
    data_path = (ROOT_DIR / args.data_path).resolve()
    t_start = time.time()
    must_train = {c: args.train or not shipped_checkpoint(CLASS_CFGS[c]).is_file() for c in args.classes}
    sequences = set()
    for category in args.classes:
        for mode in ('train', 'test') if must_train[category] else ('test',):
            sequences.update(split_sequences(CLASS_CFGS[category], mode))
    ensure_sequences(data_path, sequences, args.frames, logger)

    per_class, plots, ckpts = {}, [], {}
    for category in args.classes:
        cfg_file = CLASS_CFGS[category]
        ckpt = shipped_checkpoint(cfg_file)
        if must_train[category]:
            logger.info(f'{category}: ' + ('--train given' if args.train else f'no shipped checkpoint at {ckpt}')
                        + f'; training {args.epochs} x {args.max_iters_per_epoch} iterations (a short budget: '
                          f'far from the numbers of a full run)')
            ckpt = train_short(cfg_file, data_path, args, output_dir, logger)
        ckpts[category] = str(ckpt)
        test_set, tracklets, results = evaluate_class(category, cfg_file, ckpt, data_path, args, logger)
        per_class[category] = results
        plots += save_plots(category, test_set, tracklets, results, output_dir, args.num_plots)

    table = format_comparison(per_class)
    print(f'\nOne-pass tracking on the synthetic test split (Success / Precision, x100; '
          f'{protocol_of(CLASS_CFGS[args.classes[0]])}; {environment()}):\n' + table + '\n')
    summary = {category: {name: {'summary': res['summary'], 'seconds': res['seconds'], 'fps': res['fps']}
                          for name, res in results.items()} for category, results in per_class.items()}
    with open(output_dir / 'summary.json', 'w') as f:
        json.dump({'checkpoints': ckpts, 'results': summary, 'seconds': time.time() - t_start,
                   'environment': environment()}, f, indent=2)
    logger.info('BEV figures: ' + ', '.join(str(p) for p in plots))
    logger.info(f'demo done in {time.time() - t_start:.0f} s; results in {output_dir}')
    return per_class


if __name__ == '__main__':
    run_main(main)
