"""One-pass tracking evaluation (Success / Precision: pcdet_sot/tracking/metrics.py) of a checkpoint,
a checkpoint folder or a baseline.

    python tools/test.py --cfg_file cfgs/synthetic_models/pillartrack_small_car.yaml --ckpt CKPT
    python tools/test.py --cfg_file ... --eval_all                      # every ckpt of the run
    python tools/test.py --cfg_file ... --tracker constant_velocity     # a baseline, no network
    python tools/test.py --cfg_file ... --ckpt CKPT --oracle search_at_gt template_from_gt   # given the ground truth
    torchrun --nproc_per_node 2 tools/test.py --launcher pytorch --cfg_file ... --ckpt CKPT

Prints Success/Precision per class and the means; writes ``results.json`` (one record per
frame, see ``pcdet_sot/tracking/evaluator.py``) and ``summary.json`` under
``output/<EXP_GROUP_PATH>/<TAG>/<extra_tag>/eval/<epoch_N | ckpt name | baseline>/<split>/``.
``--oracle`` runs (``pcdet_sot/tracking/oracle.py``) go to ``<run>_oracle_<names>/``.
A ``CHECKPOINT MISMATCH`` warning of the checkpoint's load (trained for another class or config)
is repeated under the results table and stored in ``summary.json`` (``checkpoint_mismatch``).
``--eval_all`` reports an unusable checkpoint (unreadable, damaged, not matching the model),
goes on with the others and exits with status 1 at the end.
"""
import argparse
import copy
import json
import logging
import sys
from pathlib import Path

import pcdet_sot  # noqa: F401, I001  (first: the OpenMP wait policy before torch loads, pcdet_sot/utils/threads.py)
import torch

from pcdet_sot.config import cfg as default_cfg
from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file, log_config_to_file, set_experiment_names
from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.baselines import BASELINES
from pcdet_sot.tracking.bootstrap import format_intervals
from pcdet_sot.tracking.builder import build_model, tracker_factory
from pcdet_sot.tracking.metrics import format_table
from pcdet_sot.tracking.online_tracker import TEMPLATE_MODES
from pcdet_sot.tracking.oracle import ORACLES
from pcdet_sot.utils import checkpoint as ckpt_utils
from pcdet_sot.utils import common_utils
from pcdet_sot.utils.machine import environment
from tool_utils import build_dataloader_or_hint, parse_tool_args, run_main


def parse_config(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', type=str, required=True, help='model config (YAML)')
    parser.add_argument('--ckpt', type=str, default=None, help='checkpoint to evaluate')
    parser.add_argument('--eval_all', action='store_true', help='evaluate every checkpoint of --ckpt_dir')
    parser.add_argument('--ckpt_dir', type=str, default=None,
                        help='for --eval_all (default: the ckpt folder of this cfg / extra_tag)')
    parser.add_argument('--tracker', choices=('model',) + BASELINES, default='model',
                        help='the network (needs --ckpt) or a baseline')
    parser.add_argument('--template_mode', choices=TEMPLATE_MODES, default=None,
                        help='default: TEST.TEMPLATE_MODE of the config')
    parser.add_argument('--oracle', nargs='+', choices=ORACLES, default=(),
                        help='give the tracker the ground truth: search at the frame\'s box / template cut by it')
    parser.add_argument('--batch_size', type=int, default=1,
                        help='tracklets advanced together per network call (1 = strictly one by one)')
    parser.add_argument('--split', type=str, default=None, help='default: DATA_SPLIT.test of the config')
    parser.add_argument('--max_tracklets', type=int, default=None, help='only the first N tracklets (smoke runs)')
    parser.add_argument('--launcher', choices=['none', 'pytorch'], default='none')
    parser.add_argument('--extra_tag', type=str, default='default')
    parser.add_argument('--eval_tag', type=str, default='default', help='sub-folder of the eval output')
    parser.add_argument('--infer_time', action='store_true', help='report frames per second of tracking')
    parser.add_argument('--output_root', type=str, default=None, help='default: <repo>/output')
    parser.add_argument('--set', dest='set_cfgs', default=None, nargs=argparse.REMAINDER,
                        help='override config keys: --set DATA_CONFIG.DATA_PATH /data/... (KEY VALUE pairs '
                             'up to the next --flag)')
    args = parse_tool_args(parser, argv)
    cfg = copy.deepcopy(default_cfg)  # a fresh config per call: main() may run twice in one process
    if args.tracker == 'model' and not args.eval_all and args.ckpt is None:
        parser.error('--ckpt is required to evaluate the network (or use --eval_all, or --tracker <baseline>)')
    if args.tracker != 'model' and (args.ckpt or args.eval_all):
        parser.error(f'--tracker {args.tracker} is a baseline: it takes no --ckpt / --eval_all')
    if args.tracker != 'model' and args.oracle:
        parser.error(f'--oracle runs the network: --tracker {args.tracker} takes none')
    cfg_from_yaml_file(args.cfg_file, cfg)
    set_experiment_names(cfg, args.cfg_file)
    if args.set_cfgs is not None:
        cfg_from_list(args.set_cfgs, cfg)
    return args, cfg


def class_names_of(test_set):
    return list(test_set.frame_dataset.category_names(test_set.category))


class MismatchRecorder(logging.Handler):
    """Keeps the ``CHECKPOINT MISMATCH`` warnings that :mod:`pcdet_sot.utils.checkpoint` logs
    while it is attached (``with MismatchRecorder() as found: build_model(...)``)."""

    LOGGER = 'pcdet_sot.utils.checkpoint'

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        if record.getMessage().startswith('CHECKPOINT MISMATCH'):
            self.messages.append(record.getMessage())

    def __enter__(self):
        logging.getLogger(self.LOGGER).addHandler(self)
        return self.messages

    def __exit__(self, *exc):
        logging.getLogger(self.LOGGER).removeHandler(self)


def evaluate_one(args, cfg, test_set, tracklets, split, eval_dir, logger, ckpt=None):
    """Evaluate the network (``ckpt``) or the baseline of ``args.tracker``; returns the summary dict."""
    rank, world_size = common_utils.get_dist_info()
    mismatch = []
    if args.tracker == 'model':
        with MismatchRecorder() as mismatch:
            model = build_model(cfg, ckpt, logger=logger)
        make = tracker_factory(cfg, model, test_set.processor, args.template_mode, oracles=args.oracle)
        mode = args.template_mode or cfg.get('TEST', {}).get('TEMPLATE_MODE', 'first_and_previous')
    else:
        make, mode = tracker_factory(cfg, baseline=args.tracker), None
    records, summary, timing = evaluator.evaluate(make, test_set.frame_dataset, tracklets,
                                                  class_names=class_names_of(test_set),
                                                  batch_size=args.batch_size, logger=logger,
                                                  tracker_name=cfg.MODEL.NAME if args.tracker == 'model' else args.tracker)
    counts = evaluator.fallback_counts(records)
    oracle = f" oracle {'+'.join(args.oracle)}" if args.oracle else ''
    logger.info(f"{args.tracker}{' ' + str(ckpt) if ckpt else ''}{oracle} on {test_set.category} "
                f"({len(tracklets)} tracklets):\n{format_table(summary)}\n{format_intervals(summary)}")
    logger.info(f'frame status counts: {counts}')
    for text in mismatch:   # logged before the progress bar: said again where the numbers are
        logger.warning(f'these results are of a mismatched checkpoint: {text}')
    if args.infer_time and timing.get('fps'):
        logger.info(f"tracking speed: {timing['fps']:.1f} frames/s on rank {rank} "
                    f"({timing['track_frames']} frames in {timing['track_seconds']:.1f} s, "
                    f"batch size {args.batch_size}, device {'cuda' if torch.cuda.is_available() else 'cpu'})")
    out = {'summary': summary, 'tracker': args.tracker, 'cfg_file': args.cfg_file,
           'ckpt': str(ckpt) if ckpt else None, 'template_mode': mode, 'category': test_set.category,
           'oracle': list(args.oracle), 'split': split, 'tracklets': len(tracklets), 'status_counts': counts,
           'world_size': world_size, 'batch_size': args.batch_size,
           'fps_rank0': timing.get('fps') if args.infer_time else None, 'environment': environment(),
           'checkpoint_mismatch': mismatch[0] if mismatch else None}
    if rank == 0:
        eval_dir.mkdir(parents=True, exist_ok=True)
        with open(eval_dir / 'results.json', 'w') as f:
            json.dump(records, f)
        with open(eval_dir / 'summary.json', 'w') as f:
            json.dump(out, f, indent=2)
        logger.info(f'results written to {eval_dir}')
    return out


def main(argv=None):
    args, cfg = parse_config(argv)
    if args.launcher == 'pytorch':
        common_utils.init_dist_pytorch()
    rank, world_size = common_utils.get_dist_info()
    common_utils.set_random_seed(0)

    output_dir, logger = common_utils.open_run_dir(cfg, args.extra_tag, 'eval/log_eval_{}.txt', args.output_root,
                                                   rank=rank)
    eval_root = output_dir / 'eval'
    oracle_tag = f"_oracle_{'+'.join(args.oracle)}" if args.oracle else ''   # oracle runs: a folder of their own
    log_config_to_file(cfg, logger=logger)

    test_set, _, _ = build_dataloader_or_hint(args.cfg_file, cfg.DATA_CONFIG, 'test', batch_size=1, dist=False,
                                              workers=0, split=args.split, logger=logger)
    split = args.split or cfg.DATA_CONFIG.get('DATA_SPLIT', {}).get('test', 'test')
    tracklets = test_set.tracklets[:args.max_tracklets] if args.max_tracklets else test_set.tracklets

    results = {}
    if args.tracker != 'model':
        results[args.tracker] = evaluate_one(args, cfg, test_set, tracklets, split,
                                             eval_root / f'baseline_{args.tracker}' / split / args.eval_tag, logger)
    elif not args.eval_all:
        name = f'epoch_{ckpt_utils.checkpoint_epoch(args.ckpt)}' if ckpt_utils.checkpoint_epoch(args.ckpt) \
            is not None else Path(args.ckpt).stem
        results[name] = evaluate_one(args, cfg, test_set, tracklets, split, eval_root / (name + oracle_tag) / split /
                                     args.eval_tag, logger, ckpt=args.ckpt)
    else:
        ckpt_dir = Path(args.ckpt_dir) if args.ckpt_dir else output_dir / 'ckpt'
        ckpts = ckpt_utils.list_checkpoints(ckpt_dir)
        if not ckpts:
            raise FileNotFoundError(f'--eval_all: no checkpoint_epoch_N.pth in {ckpt_dir}')
        for ckpt in ckpts:
            name = f'epoch_{ckpt_utils.checkpoint_epoch(ckpt)}'
            try:
                results[name] = evaluate_one(args, cfg, test_set, tracklets, split,
                                             eval_root / (name + oracle_tag) / split / args.eval_tag, logger,
                                             ckpt=ckpt)
            except ckpt_utils.CheckpointError as err:  # one bad file does not stop the others
                logger.error(f'--eval_all: skipping {ckpt}: {err}')
                results[name] = {'error': str(err), 'ckpt': str(ckpt)}
        lines = [f"{'checkpoint':>12s}  {'Success':>8s}  {'Precision':>9s}  (mean by frame)"]
        for name, res in results.items():
            if 'error' in res:
                lines.append(f"{name:>12s}  unusable: {res['error']}")
                continue
            by_frame = res['summary']['mean_by_frame']
            lines.append(f"{name:>12s}  {by_frame['success']:8.2f}  {by_frame['precision']:9.2f}")
        logger.info('all checkpoints:\n' + '\n'.join(lines))
    common_utils.barrier()
    if args.launcher == 'pytorch':
        torch.distributed.destroy_process_group()
    return results


if __name__ == '__main__':
    results = run_main(main)
    sys.exit(1 if any('error' in res for res in results.values()) else 0)
