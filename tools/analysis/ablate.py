"""Ablation runner: backbone depths and PFE vs PE-PFE (the paper's block-number and overall
ablation tables), trained and evaluated with the repository's own tools.

    python tools/analysis/ablate.py --cfg_file cfgs/synthetic_models/pillartrack_small_car.yaml \\
        --epochs 8 --iters 550 --max_tracklets 64
    python tools/analysis/ablate.py --cfg_file cfgs/kitti_models/pillartrack_car.yaml --macs_only   # cost column only

A variant is ``DEPTHS:VFE``: depths as digits (``3111``) or comma separated (``3,1,1,1``),
VFE ``PFE`` (PillarVFE) or ``PE-PFE`` (PyramidPillarVFE); it becomes the overrides
``MODEL.BACKBONE_2D.DEPTHS [..] MODEL.VFE.NAME ..`` on top of ``--cfg_file`` and ``--set``
(the other settings, MLP ratios included, stay the config's). The default variants are the
paper's: depths [1,1,1,1], [2,1,1,1], [3,1,1,1], [4,1,1,1], [3,4,6,3] with PFE, and
[3,4,6,3], [3,1,1,1] with PE-PFE.

Per variant: backbone MACs of one BEV map (``tools/analysis/count_flops.py``'s ``model_cost``), training
with ``tools/train.py`` in a process of its own (``--epochs`` x at most ``--iters`` iterations, seed fixed; run folder
``<output_root>/<cfg group>/<cfg name>/<prefix>_<variant>``, so a rerun resumes or reuses it),
then one-pass evaluation of the last checkpoint with ``tools/test.py``. The run folder gets
``variant.yaml`` (the config plus the variant's overrides) for using its checkpoints with the
other tools. Writes ``ablation.md`` and ``ablation.json`` under ``--output_dir``.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

import yaml

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

from pcdet_sot.config import ROOT_DIR, cfg_from_list, cfg_from_yaml_file, set_experiment_names  # noqa: E402
from pcdet_sot.utils import checkpoint as ckpt_utils  # noqa: E402
from pcdet_sot.utils.common_utils import run_dir_of  # noqa: E402
from tool_utils import load_tool, parse_tool_args, run_main  # noqa: E402

VFE_NAMES = {'PFE': 'PillarVFE', 'PE-PFE': 'PyramidPillarVFE'}
PAPER_VARIANTS = ('1111:PFE', '2111:PFE', '3111:PFE', '4111:PFE', '3463:PFE', '3463:PE-PFE', '3111:PE-PFE')


def parse_variant(text):
    """``'3111:PE-PFE'`` / ``'3,1,1,1:PFE'`` -> ``{'name', 'depths', 'vfe', 'overrides'}``."""
    if text.count(':') != 1:
        raise ValueError(f"variant {text!r}: expected DEPTHS:VFE, e.g. 3111:PE-PFE (VFE one of {', '.join(VFE_NAMES)})")
    depths_text, vfe = text.split(':')
    parts = depths_text.split(',') if ',' in depths_text else list(depths_text)
    if not parts or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
        raise ValueError(f"variant {text!r}: depths must be positive integers, e.g. 3111 or 3,1,1,1")
    if vfe not in VFE_NAMES:
        raise ValueError(f"variant {text!r}: unknown VFE {vfe!r}; valid: {', '.join(VFE_NAMES)}")
    depths = [int(p) for p in parts]
    name = f"d{''.join(str(d) for d in depths)}_{vfe.lower().replace('-', '')}"
    overrides = ['MODEL.BACKBONE_2D.DEPTHS', '[' + ','.join(str(d) for d in depths) + ']',
                 'MODEL.VFE.NAME', VFE_NAMES[vfe]]
    return {'name': name, 'depths': depths, 'vfe': vfe, 'overrides': overrides}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', required=True)
    parser.add_argument('--variants', nargs='+', default=list(PAPER_VARIANTS), help='DEPTHS:VFE entries')
    parser.add_argument('--epochs', type=int, default=None, help='default: OPTIMIZATION.NUM_EPOCHS')
    parser.add_argument('--iters', type=int, default=None, help='at most this many iterations per epoch')
    parser.add_argument('--batch_size', type=int, default=None, help='training batch (default: the config)')
    parser.add_argument('--workers', type=int, default=0)
    parser.add_argument('--max_tracklets', type=int, default=None, help='evaluate on the first N test tracklets')
    parser.add_argument('--eval_batch_size', type=int, default=1, help='tracklets per network call in evaluation')
    parser.add_argument('--macs_only', action='store_true', help='only the cost column: no training, no evaluation')
    parser.add_argument('--prefix', default='ablate', help='run folder prefix (extra_tag = <prefix>_<variant>)')
    parser.add_argument('--output_root', default=None, help='runs go here (default: <repo>/output)')
    parser.add_argument('--output_dir', default=None, help='table folder (default: <output_root>/ablation/<cfg name>)')
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='overrides for every variant: KEY VALUE ... (up to the next --flag)')
    args = parse_tool_args(parser, argv)
    try:
        args.variant_specs = [parse_variant(v) for v in args.variants]
    except ValueError as err:
        parser.error(str(err))
    names = [v['name'] for v in args.variant_specs]
    if len(set(names)) != len(names):
        parser.error(f'variants repeat: {names}')
    return args


def variant_cfg(cfg_file, common, overrides):
    cfg = cfg_from_yaml_file(cfg_file)
    set_experiment_names(cfg, cfg_file)
    cfg_from_list(list(common) + list(overrides), cfg)
    return cfg


def write_variant_cfg(path, cfg_file, overrides):
    """A config file for a variant: ``_BASE_CONFIG_`` (absolute) plus the ``--set`` overrides as
    nested sections, so the other tools (test.py, eval_robustness.py, ...) can load its checkpoint."""
    tree = {'_BASE_CONFIG_': str(Path(cfg_file).resolve())}
    for key, value in zip(overrides[0::2], overrides[1::2]):
        node = tree
        *parents, leaf = key.split('.')
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = yaml.safe_load(value)
    Path(path).write_text(yaml.safe_dump(tree, sort_keys=False))
    return Path(path)


def run_variant(args, spec, count_flops):
    """Cost, then (unless ``--macs_only``) training and evaluation of one variant: its table row."""
    common = list(args.set_cfgs or [])
    overrides = common + spec['overrides']
    cfg = variant_cfg(args.cfg_file, [], overrides)
    cost = count_flops.model_cost(cfg)
    row = {'variant': spec['name'], 'depths': spec['depths'], 'vfe': spec['vfe'],
           'params_m': cost['params']['total'] / 1e6, 'backbone_gmacs_per_map': cost['backbone_per_map'] / 1e9,
           'total_gmacs': cost['macs']['total'] / 1e9, 'grid': cost['grid']}
    if args.macs_only:
        return row
    tag = f"{args.prefix}_{spec['name']}"
    flags = ['--cfg_file', str(args.cfg_file), '--extra_tag', tag]
    if args.output_root:
        flags += ['--output_root', str(args.output_root)]
    train_flags = flags + ['--workers', str(args.workers), '--fix_random_seed', '--max_ckpt_save_num', '1']
    for flag, value in (('--epochs', args.epochs), ('--max_iters_per_epoch', args.iters),
                        ('--batch_size', args.batch_size)):
        if value is not None:
            train_flags += [flag, str(value)]
    run_tool('train', train_flags + ['--set'] + overrides)
    run_dir = run_dir_of(cfg, tag, args.output_root)
    ckpt = ckpt_utils.find_latest_checkpoint(run_dir / 'ckpt')
    if ckpt is None:
        raise FileNotFoundError(f"variant {spec['name']}: training left no checkpoint in {run_dir}/ckpt")
    row['cfg_file'] = str(write_variant_cfg(run_dir / 'variant.yaml', args.cfg_file, overrides))
    test_flags = flags + ['--ckpt', str(ckpt), '--batch_size', str(args.eval_batch_size), '--eval_tag', 'ablate']
    if args.max_tracklets:
        test_flags += ['--max_tracklets', str(args.max_tracklets)]
    run_tool('test', test_flags + ['--set'] + overrides)
    epoch = ckpt_utils.checkpoint_epoch(ckpt)
    split = cfg.DATA_CONFIG.get('DATA_SPLIT', {}).get('test', 'test')
    result = json.loads((run_dir / 'eval' / f'epoch_{epoch}' / split / 'ablate' / 'summary.json').read_text())
    by_frame = result['summary']['mean_by_frame']
    row.update(success=by_frame['success'], precision=by_frame['precision'], frames=by_frame['frames'],
               tracklets=result['tracklets'], epoch=epoch, ckpt=str(ckpt))
    return row


def run_tool(name, flags):
    """The user CLI tools/<name>.py in a process of its own: run in one process, every variant after the first
    trained 10-40x slower (a thread left busy by the previous run; docs/analysis.md)."""
    subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / f'{name}.py'), *flags], check=True)


def format_markdown(rows):
    with_scores = any('success' in r for r in rows)
    head = '| variant | depths | VFE | params (M) | backbone GMACs / map |'
    lines = [head + (' Success | Precision |' if with_scores else ''), '|' + '---|' * (7 if with_scores else 5)]
    for r in rows:
        line = (f"| {r['variant']} | {r['depths']} | {r['vfe']} | {r['params_m']:.2f} | "
                f"{r['backbone_gmacs_per_map']:.3f} |")
        if with_scores:
            line += f" {r['success']:.1f} | {r['precision']:.1f} |"
        lines.append(line)
    return '\n'.join(lines)


def main(argv=None):
    args = parse_args(argv)
    count_flops = load_tool('analysis/count_flops')
    rows = [run_variant(args, spec, count_flops) for spec in args.variant_specs]
    root = Path(args.output_root) if args.output_root else ROOT_DIR / 'output'
    out = Path(args.output_dir) if args.output_dir else root / 'ablation' / Path(args.cfg_file).stem
    out.mkdir(parents=True, exist_ok=True)
    table = format_markdown(rows)
    settings = {'cfg_file': str(args.cfg_file), 'epochs': args.epochs, 'iters': args.iters,
                'batch_size': args.batch_size, 'max_tracklets': args.max_tracklets, 'set': args.set_cfgs,
                'macs_only': args.macs_only}
    (out / 'ablation.json').write_text(json.dumps({'settings': settings, 'rows': rows}, indent=2))
    (out / 'ablation.md').write_text(table + '\n')
    print(table)
    print(f'written to {out}')
    return rows


if __name__ == '__main__':
    run_main(main)
