"""Robustness of checkpoints to perturbed inputs (the paper's PFE vs PE-PFE table).

    python tools/analysis/eval_robustness.py \\
        --cfg_file cfgs/synthetic_models/smat_small_car.yaml cfgs/synthetic_models/pillartrack_small_car.yaml \\
        --ckpt smat.pth pillartrack.pth --names PFE PE-PFE --batch_size 8

Each checkpoint is evaluated by the one evaluator (``pcdet_sot.tracking.evaluator``) on the
test tracklets of its config, clean (``none``) and with every tracklet perturbed by one
seeded random draw (``pcdet_sot/tracking/perturbation.py``): scaling U(0.8, 1.2), translation
U(+-1.2 m) per axis of ``--translation_axes``, rotation U(+-45 deg), applied to the scans and
the ground truth alike. ``--strength`` scales the ranges. The draws depend only on
``--seed`` and each tracklet's (sequence, object id), so every checkpoint sees the same ones.

Prints one row per checkpoint (Success / Precision, mean by frame, per perturbation) and
writes ``robustness.json`` and ``robustness.md`` under ``--output_dir``.
"""
import argparse
import json
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

from pcdet_sot.config import ROOT_DIR  # noqa: E402
from pcdet_sot.datasets import build_dataloader  # noqa: E402
from pcdet_sot.tracking import evaluator  # noqa: E402
from pcdet_sot.tracking.analysis import check_checkpoint_args, checkpoint_labels, load_cfg  # noqa: E402
from pcdet_sot.tracking.builder import build_model, tracker_factory  # noqa: E402
from pcdet_sot.tracking.perturbation import PERTURBATIONS, PerturbedTracklets  # noqa: E402
from pcdet_sot.utils import common_utils  # noqa: E402
from tool_utils import parse_tool_args, run_main  # noqa: E402

TITLES = {'none': 'Baseline', 'scale': 'Scale', 'translation': 'Translation', 'rotation': 'Rotation'}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', nargs='+', required=True, help='model config per checkpoint (or one for all)')
    parser.add_argument('--ckpt', nargs='+', required=True, help='checkpoints to compare')
    parser.add_argument('--names', nargs='+', default=None, help='row names (default: from the checkpoint paths)')
    parser.add_argument('--perturbations', nargs='+', choices=PERTURBATIONS, default=list(PERTURBATIONS))
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--strength', type=float, default=1.0, help='multiplies every range (0: clean)')
    parser.add_argument('--translation_axes', default='xyz', help="axes translated, letters of 'xyz'")
    parser.add_argument('--split', default=None, help='default: DATA_SPLIT.test of each config')
    parser.add_argument('--max_tracklets', type=int, default=None, help='only the first N tracklets')
    parser.add_argument('--tracklet_stride', type=int, default=1,
                        help='every k-th test tracklet (a subset spread over the sequences), before --max_tracklets')
    parser.add_argument('--batch_size', type=int, default=1, help='tracklets advanced together per network call')
    parser.add_argument('--template_mode', default=None, help='default: TEST.TEMPLATE_MODE of the config')
    parser.add_argument('--output_dir', default=None, help='default: <repo>/output/robustness')
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='config overrides applied to every config: KEY VALUE ... (up to the next '
                             '--flag)')
    args = parse_tool_args(parser, argv)
    check_checkpoint_args(parser, args)
    return args


def evaluate_checkpoint(cfg, ckpt, perturbations, seed=0, strength=1.0, translation_axes='xyz', split=None,
                        max_tracklets=None, tracklet_stride=1, batch_size=1, template_mode=None, logger=None):
    """``{perturbation: {'success', 'precision', 'frames', 'summary'}}`` of one checkpoint."""
    if tracklet_stride < 1:
        raise ValueError(f'tracklet_stride must be >= 1, got {tracklet_stride}')
    test_set = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False, split=split,
                                logger=logger)[0]
    tracklets = test_set.tracklets[::tracklet_stride]
    tracklets = tracklets[:max_tracklets] if max_tracklets else tracklets
    if not tracklets:
        raise ValueError(f'no {test_set.category} test tracklets in {cfg.DATA_CONFIG.DATA_PATH} '
                         f'(split {split or "default"})')
    model = build_model(cfg, ckpt, logger=logger)
    make = tracker_factory(cfg, model, test_set.processor, template_mode)
    class_names = list(test_set.frame_dataset.category_names(test_set.category))
    out = {}
    for kind in perturbations:
        perturbed = PerturbedTracklets(test_set.frame_dataset, tracklets, kind, seed=seed, strength=strength,
                                       translation_axes=translation_axes)
        records, summary, _ = evaluator.evaluate(make, perturbed, perturbed.tracklets, class_names=class_names,
                                                 batch_size=batch_size, show_pbar=False)
        by_frame = summary['mean_by_frame']
        out[kind] = {'success': by_frame['success'], 'precision': by_frame['precision'],
                     'frames': by_frame['frames'], 'tracklets': len(tracklets),
                     'status_counts': evaluator.fallback_counts(records), 'summary': summary}
        if logger is not None:
            logger.info(f"{ckpt} {kind}: Success {by_frame['success']:.2f}, Precision {by_frame['precision']:.2f} "
                        f"({by_frame['frames']} frames)")
    return out


def format_markdown(rows, perturbations):
    """``rows``: ``{name: {'category', perturbation: {'success', 'precision'}}}`` -> a markdown table."""
    head = '| checkpoint | class | ' + ' | '.join(f'{TITLES[k]} Succ. | {TITLES[k]} Prec.' for k in perturbations) + ' |'
    lines = [head, '|' + '---|' * (2 + 2 * len(perturbations))]
    for name, row in rows.items():
        cells = ' | '.join(f"{row[k]['success']:.1f} | {row[k]['precision']:.1f}" for k in perturbations)
        lines.append(f"| {name} | {row['category']} | {cells} |")
    return '\n'.join(lines)


def main(argv=None):
    args = parse_args(argv)
    common_utils.set_random_seed(0)
    output_dir = Path(args.output_dir) if args.output_dir else ROOT_DIR / 'output' / 'robustness'
    output_dir.mkdir(parents=True, exist_ok=True)
    logger = common_utils.create_logger(output_dir / 'log_robustness.txt')
    logger.info(f"command: {' '.join([sys.executable] + sys.argv)}")
    cfg_files = args.cfg_file * len(args.ckpt) if len(args.cfg_file) == 1 else args.cfg_file
    names = args.names or checkpoint_labels(args.ckpt)
    rows = {}
    for name, cfg_file, ckpt in zip(names, cfg_files, args.ckpt):
        cfg = load_cfg(cfg_file, args.set_cfgs)
        results = evaluate_checkpoint(cfg, ckpt, args.perturbations, seed=args.seed, strength=args.strength,
                                      translation_axes=args.translation_axes, split=args.split,
                                      max_tracklets=args.max_tracklets, tracklet_stride=args.tracklet_stride,
                                      batch_size=args.batch_size,
                                      template_mode=args.template_mode, logger=logger)
        rows[name] = dict(results, cfg_file=str(cfg_file), ckpt=str(ckpt),
                          category=cfg.DATA_CONFIG.CATEGORY)
    table = format_markdown(rows, args.perturbations)
    settings = {'seed': args.seed, 'strength': args.strength, 'translation_axes': args.translation_axes,
                'split': args.split, 'max_tracklets': args.max_tracklets, 'tracklet_stride': args.tracklet_stride,
                'perturbations': args.perturbations}
    (output_dir / 'robustness.json').write_text(json.dumps({'settings': settings, 'rows': rows}, indent=2))
    (output_dir / 'robustness.md').write_text(table + '\n')
    logger.info('robustness (Success / Precision, mean by frame):\n' + table)
    logger.info(f'written to {output_dir}')
    return rows


if __name__ == '__main__':
    run_main(main)
