"""Headline accuracy on the synthetic test split: the paper's protocol first, then the
constant-velocity search and the first-box-point filter as further rows, then the baselines.

    python tools/bench/bench_accuracy.py [--classes Car Pedestrian] [--batch_size 8] [--write]

Per class, the config of tools/demo.py with its shipped checkpoint (``--ckpt`` to replace it;
one per class), one-pass tracking of the test split, Success / Precision (x100, mean by frame):

========================== ===================== ==========================================
row                        TEST.MOTION_MODEL     test tracklets
========================== ===================== ==========================================
paper protocol             none                  every one (EVAL_MIN_FIRST_BOX_POINTS 0)
+ constant-velocity search constant_velocity     every one
+ first-box-point filter   none                  >= 1 LiDAR point in the first box (1)
previous box (baseline)    -                     every one
constant velocity          -                     every one
========================== ===================== ==========================================

The data must be the current generator's (its stamps are checked); the sequences the split
needs are made when absent, as the demo does. The
``## Synthetic accuracy (tools/bench/bench_accuracy.py)`` section is printed, and written into
docs/benchmarks.md with ``--write``.
"""
import argparse
import json
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads, pcdet_sot/utils/threads.py)
import torch  # noqa: E402

from pcdet_sot.config import ROOT_DIR, cfg_from_list, cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets import build_dataloader  # noqa: E402
from pcdet_sot.datasets.synthetic import stamp_path  # noqa: E402
from pcdet_sot.tracking import evaluator  # noqa: E402
from pcdet_sot.tracking.builder import build_model, tracker_factory  # noqa: E402
from pcdet_sot.utils.common_utils import create_logger  # noqa: E402

from bench_report import add_write_flag, display_path, footer, publish  # noqa: E402
from demo import CLASS_CFGS, shipped_checkpoint  # noqa: E402
from make_synthetic import ensure_sequences, split_sequences  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## Synthetic accuracy (tools/bench/bench_accuracy.py)'
# (row label, tracker: 'model' or a baseline name, TEST.MOTION_MODEL, EVAL_MIN_FIRST_BOX_POINTS)
ROWS = (('PillarTrack, paper protocol (motion model none, every tracklet)', 'model', 'none', 0),
        ('PillarTrack + constant-velocity search (every tracklet)', 'model', 'constant_velocity', 0),
        ('PillarTrack + first-box-point filter (motion model none, >= 1 point)', 'model', 'none', 1),
        ('previous box (baseline, every tracklet)', 'previous', 'none', 0),
        ('constant velocity (baseline, every tracklet)', 'constant_velocity', 'none', 0))


def row_config(cfg_file, data_path, motion_model, min_points):
    cfg = cfg_from_yaml_file(cfg_file)
    cfg_from_list(['TEST.MOTION_MODEL', motion_model, 'DATA_CONFIG.EVAL_MIN_FIRST_BOX_POINTS', str(min_points),
                   'DATA_CONFIG.DATA_PATH', str(Path(data_path) / 'training')], cfg)
    return cfg


def evaluate_rows(category, cfg_file, ckpt, data_path, batch_size, rows=ROWS):
    """``[{'row', 'tracklets', 'frames', 'success', 'precision', 'success_interval',
    'precision_interval'}]`` of one class, in ``rows`` order (intervals: the evaluator's 95%
    bootstrap over tracklets)."""
    model, out = None, []
    for label, tracker, motion, min_points in rows:
        cfg = row_config(cfg_file, data_path, motion, min_points)
        test_set = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False)[0]
        if tracker == 'model':
            model = model if model is not None else build_model(cfg, ckpt)
            make, name = tracker_factory(cfg, model, test_set.processor), cfg.MODEL.NAME
        else:
            make, name = tracker_factory(cfg, baseline=tracker), tracker
        _, summary, _ = evaluator.evaluate(make, test_set.frame_dataset, test_set.tracklets,
                                           class_names=[category], batch_size=batch_size if tracker == 'model' else 1,
                                           tracker_name=name)
        result = summary['classes'][category]
        out.append(dict(row=label, tracklets=len(test_set.tracklets), frames=result['frames'],
                        success=result['success'], precision=result['precision'],
                        success_interval=result.get('success_interval'),
                        precision_interval=result.get('precision_interval')))
    return out


def data_stamp(data_path, sequences):
    """``generator version V, seed S, F frames, sequences [...]`` from the sequences' stamps."""
    stamps = [json.loads(stamp_path(data_path, s).read_text()) for s in sequences]
    keys = ('generator_version', 'seed', 'num_frames')
    values = {k: sorted({st[k] for st in stamps}) for k in keys}
    return (f"synthetic test sequences {sequences} of `{display_path(data_path)}`, generator version "
            f"{'/'.join(map(str, values['generator_version']))}, seed {'/'.join(map(str, values['seed']))}, "
            f"{'/'.join(map(str, values['num_frames']))} frames each (stamps in `training/synthetic/`)")


def _interval(ci):
    return '-' if ci is None else f'[{ci[0]:.1f}, {ci[1]:.1f}]'


def table(per_class):
    lines = ['| class | row | tracklets | frames | Success | 95% interval | Precision | 95% interval |',
             '|---|---|---|---|---|---|---|---|']
    for category, rows in per_class.items():
        for r in rows:
            lines.append(f"| {category} | {r['row']} | {r['tracklets']} | {r['frames']} | {r['success']:.2f} | "
                         f"{_interval(r['success_interval'])} | {r['precision']:.2f} | "
                         f"{_interval(r['precision_interval'])} |")
    return '\n'.join(lines)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--classes', nargs='+', default=list(CLASS_CFGS), choices=list(CLASS_CFGS))
    parser.add_argument('--cfg_file', nargs='+', default=None, help='one per class (default: the demo\'s)')
    parser.add_argument('--ckpt', nargs='+', default=None, help='one per class (default: the shipped ones)')
    parser.add_argument('--data_path', default='data/synthetic_kitti', help='holds training/')
    parser.add_argument('--frames', type=int, default=100, help='frames per sequence when making the data')
    parser.add_argument('--batch_size', type=int, default=8, help='tracklets advanced together by the network')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    for name in ('cfg_file', 'ckpt'):
        if getattr(args, name) is not None and len(getattr(args, name)) != len(args.classes):
            parser.error(f'--{name} takes one value per class ({len(args.classes)}: {" ".join(args.classes)})')
    return args


def main(argv=None):
    args = parse_args(argv)
    torch.manual_seed(0)
    data_path = (ROOT_DIR / args.data_path).resolve()
    cfg_files = args.cfg_file or [CLASS_CFGS[c] for c in args.classes]
    ckpts = args.ckpt or [shipped_checkpoint(CLASS_CFGS[c]) for c in args.classes]
    sequences = sorted({s for f in cfg_files for s in split_sequences(f, 'test')})
    ensure_sequences(data_path, sequences, args.frames, create_logger())
    per_class = {c: evaluate_rows(c, f, k, data_path, args.batch_size)
                 for c, f, k in zip(args.classes, cfg_files, ckpts)}
    checkpoints = ', '.join(f'{c}: `{display_path(k)}`' for c, k in zip(args.classes, ckpts))
    body = f"""One-pass tracking of the synthetic test split, Success / Precision (x100, mean by frame), per
class: the network under the paper's protocol first (`TEST.MOTION_MODEL none`, every test tracklet),
then with the constant-velocity search (`TEST.MOTION_MODEL constant_velocity`) and with the
first-box-point filter (`DATA_CONFIG.EVAL_MIN_FIRST_BOX_POINTS 1`: tracklets with a LiDAR point
in their first box) as further rows, then the two baselines of `pcdet_sot/tracking/baselines.py`.
Intervals: 95% bootstrap over tracklets (`pcdet_sot/tracking/bootstrap.py`).
Checkpoints: {checkpoints}; configs: {', '.join(f'`{f}`' for f in cfg_files)}.

{table(per_class)}

{footer(data_stamp(data_path, sequences))}"""
    publish(SECTION, body, write=args.write)
    return per_class


if __name__ == '__main__':
    run_main(main)
