"""Where two trackers lose the object: two ``results.json`` of one split, compared frame by frame.

    python tools/diagnose_tracking.py RESULTS_A RESULTS_B --cfg_file CFG [--split val]
        [--names PillarTrack constant_velocity] [--out diagnosis.md] [--json diagnosis.json] [--fig_dir DIR]

``RESULTS_A`` / ``RESULTS_B``: the per-frame records ``tools/test.py`` writes
(``output/.../eval/<run>/<split>/<eval_tag>/results.json``), of the same split and tracklets.
``--cfg_file`` names the data they came from (``DATA_CONFIG.DATA_PATH``, a KITTI tracking
layout): the labels' occlusion and truncation fields and the points in each ground-truth box
are read from there (``--set`` overrides keys). The split is ``--split``, else the ``split``
of the ``summary.json`` beside the results.

Prints markdown tables (``pcdet_sot/tracking/diagnosis.py`` says what each number is): per
bin of distance, points in the box, occlusion, truncation and frames since init, the frames,
mean IoU and Success of A and B; the cause of each tracklet's loss (first frame with IoU < 0.1),
counted for A and B, and A's lost tracklets one by one. ``--out`` writes the tables to a file,
``--json`` the numbers, ``--fig_dir`` bird's-eye views of A's first ``--figures`` lost tracklets.
"""
import argparse
import json
from pathlib import Path

import pcdet_sot  # noqa: F401, I001  (first: the OpenMP wait policy before torch loads)
import numpy as np

from pcdet_sot.registry import get_module
from pcdet_sot.tracking import diagnosis
from pcdet_sot.tracking.analysis import load_cfg
from tool_utils import run_main

RECORD_KEYS = ('seq', 'obj_id', 'frame', 'frame_index', 'pred_box', 'gt_box', 'iou', 'status')


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('results', nargs=2, metavar='RESULTS', help='results.json of A and of B (tools/test.py)')
    parser.add_argument('--cfg_file', required=True, help='config of the data the results came from')
    parser.add_argument('--split', default=None, help="default: the 'split' of the summary.json beside the results")
    parser.add_argument('--names', nargs=2, default=('A', 'B'), help='what the tables call A and B')
    parser.add_argument('--out', default=None, help='write the markdown tables to this file')
    parser.add_argument('--json', dest='json_file', default=None, help='write the numbers to this JSON file')
    parser.add_argument('--fig_dir', default=None, help="bird's-eye views of A's lost tracklets go here")
    parser.add_argument('--figures', type=int, default=4, help="how many of A's lost tracklets get a figure")
    parser.add_argument('--set', dest='set_cfgs', default=None, nargs=argparse.REMAINDER,
                        help='override config keys: --set DATA_CONFIG.DATA_PATH /data/...')
    args = parser.parse_args(argv)
    if args.names[0] == args.names[1]:
        parser.error(f'--names must differ, got {list(args.names)}')
    return args


def load_results(path):
    """The records of a results.json, each checked for the keys the diagnosis reads."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'results file not found: {path}')
    with open(path) as f:
        records = json.load(f)
    if not isinstance(records, list) or not records:
        raise ValueError(f'{path}: expected a non-empty list of per-frame records (tools/test.py results.json)')
    for i, rec in enumerate(records):
        missing = [k for k in RECORD_KEYS if not isinstance(rec, dict) or k not in rec]
        if missing:
            raise KeyError(f'{path}: record {i} lacks {", ".join(missing)} (a results.json of tools/test.py '
                           f'has {", ".join(RECORD_KEYS)})')
    return records


def split_of(paths, split=None):
    """``split``, else the one ``split`` of the summary.json files beside ``paths``."""
    if split is not None:
        return split
    found = {}
    for path in paths:
        summary = Path(path).parent / 'summary.json'
        if summary.is_file():
            with open(summary) as f:
                content = json.load(f)
            if 'split' not in content:
                raise KeyError(f"{summary} has no 'split' key: pass --split")
            found[str(summary)] = content['split']
    if not found:
        raise ValueError(f'no summary.json beside {" or ".join(map(str, paths))} to say the split: pass --split')
    if len(set(found.values())) > 1:
        raise ValueError(f'the results are of different splits: {found}')
    return next(iter(found.values()))


def _number(value, digits=3):
    return '-' if value is None else f'{value:.{digits}f}'


def format_markdown(report, names):
    """The report of :func:`pcdet_sot.tracking.diagnosis.diagnose` as markdown tables."""
    a, b = names
    lines = [f"{report['tracklets']} tracklets, {report['frames']} frames after the first; "
             f"IoU per frame, Success per bin (x100)."]
    head = (f'| bin | frames | mean IoU {a} | mean IoU {b} | Success {a} | Success {b} |',
            '|---|---:|---:|---:|---:|---:|')

    def row(r):
        return (f"| {r['bin']} | {r['frames']} | {_number(r['mean_iou_a'])} | {_number(r['mean_iou_b'])} | "
                f"{_number(r['success_a'], 1)} | {_number(r['success_b'], 1)} |")
    parts = [('IoU of every frame after the first', [report['overall']])]
    parts += [(f"IoU by {part['title']}", part['rows']) for part in report['bins'].values()]
    for heading, rows in parts:
        lines += ['', f'### {heading}', '', *head, *(row(r) for r in rows)]
    lines += ['', f'### Why a tracklet is lost (first frame with IoU < {diagnosis.LOST_IOU:g})', '',
              f'| cause | {a} | {b} |', '|---|---:|---:|',
              f"| tracklets | {report['tracklets']} | {report['tracklets']} |",
              f"| lost | {len(report['lost']['a'])} | {len(report['lost']['b'])} |"]
    lines += [f"| {cause} | {report['causes']['a'][cause]} | {report['causes']['b'][cause]} |"
              for cause in diagnosis.CAUSES]
    lines += ['', f'### The tracklets {a} loses', '',
              '| seq | object | frame index / length | IoU | status | cause | heading error (deg) | '
              'centre in the box x, y, z (m) | mean IoU after |', '|---|---:|---:|---:|---|---|---:|---|---:|']
    for item in report['lost']['a']:
        centre = ', '.join(f'{v:+.2f}' for v in item['centre_in_box'])
        lines.append(f"| {item['seq']} | {item['obj_id']} | {item['frame_index']} / {item['length']} | "
                     f"{item['iou']:.3f} | {item['status']} | {item['cause']} | {item['heading_error_deg']:.1f} | "
                     f"{centre} | {_number(item['iou_after'])} |")
    return '\n'.join(lines)


def lost_figures(frame_dataset, records_a, records_b, lost, names, fig_dir, count):
    """Bird's-eye views (panels a few frames before, at and after the loss) of the first
    ``count`` tracklets of ``lost``; returns the files written."""
    from pcdet_sot.tracking.bev_plot import plot_tracklet_bev

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    tracks_a, tracks_b = diagnosis.tracklets_of(records_a), diagnosis.tracklets_of(records_b)
    written = []
    for item in lost[:count]:
        key = (item['seq'], item['obj_id'])
        recs_a, recs_b = tracks_a[key], tracks_b[key]
        k, last = item['frame_index'], len(recs_a) - 1
        positions = sorted({max(1, k - 3), k, min(last, k + 3)})
        scans = {p: frame_dataset.get_points(item['seq'], recs_a[p]['frame']) for p in positions}
        predictions = {name: np.array([r['pred_box'] for r in recs]) for name, recs in zip(names, (recs_a, recs_b))}
        out = fig_dir / f"lost_{item['seq']}_{item['obj_id']:04d}.png"
        plot_tracklet_bev(out, scans, np.array([r['gt_box'] for r in recs_a]), predictions, positions,
                          title=f"sequence {item['seq']} object {item['obj_id']}: {names[0]} lost at frame index {k} "
                                f"({item['cause']})")
        written.append(out)
    return written


def main(argv=None):
    args = parse_args(argv)
    records_a, records_b = (load_results(p) for p in args.results)
    split = split_of(args.results, args.split)
    cfg = load_cfg(args.cfg_file, args.set_cfgs)
    frame_dataset = get_module('DATASET', cfg.DATA_CONFIG.DATASET)(cfg.DATA_CONFIG, split=split)
    report = diagnosis.diagnose(records_a, records_b, diagnosis.frame_attributes(frame_dataset, records_a))
    report.update(names=list(args.names), results=[str(p) for p in args.results], cfg_file=str(args.cfg_file),
                  split=split)
    text = format_markdown(report, args.names)
    print(f'A = {args.names[0]}: {args.results[0]}\nB = {args.names[1]}: {args.results[1]}\n')
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + '\n')
        print(f'tables written to {args.out}')
    if args.json_file:
        Path(args.json_file).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_file).write_text(json.dumps(report, indent=2))
        print(f'numbers written to {args.json_file}')
    if args.fig_dir:
        for path in lost_figures(frame_dataset, records_a, records_b, report['lost']['a'], args.names,
                                 args.fig_dir, args.figures):
            print(f'figure written to {path}')
    return report


if __name__ == '__main__':
    run_main(main)
