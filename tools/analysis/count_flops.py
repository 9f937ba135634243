"""Parameters and multiply-accumulates of a tracker for one template/search pair.

    python tools/analysis/count_flops.py --cfg_file cfgs/kitti_models/pillartrack_car.yaml
    python tools/analysis/count_flops.py --cfg_file ... --set MODEL.BACKBONE_2D.MLP_RATIOS [8,8,4,4]

MACs are counted by ``torch.utils.flop_counter`` (FLOPs / 2) on random pillars of the config's
grid: ``--num_pillars`` non-empty pillars per branch, each a ``MAX_POINTS_PER_VOXEL`` slot
tensor (only the VFE depends on the number of pillars). "backbone per map" is the backbone on
one BEV map, the figure of the paper's block-number table (0.18 G for [3, 1, 1, 1] at 64 x 64).
"""
import argparse
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets.processor.pillarize import data_info_from_config  # noqa: E402
from pcdet_sot.models import build_network  # noqa: E402
from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch  # noqa: E402
from pcdet_sot.models.model_utils.flops import count_module_macs  # noqa: E402
from tool_utils import parse_tool_args, run_main  # noqa: E402

PARTS = ('vfe', 'map_to_bev', 'backbone_2d', 'neck', 'head')


def model_cost(cfg, num_pillars=512):
    """``{'params': {part: n}, 'macs': {part: n}, 'backbone_per_map': n, 'grid': [nx, ny]}``."""
    info = data_info_from_config(cfg.DATA_CONFIG)
    model = build_network(cfg.MODEL, info)
    nx, ny = int(info['grid_size'][0]), int(info['grid_size'][1])
    max_points = int(cfg.DATA_CONFIG.DATA_PROCESSOR.get('MAX_POINTS_PER_VOXEL', 32))
    batch = random_pair_batch(info, batch_size=1, num_pillars=min(num_pillars, nx * ny), max_points=max_points)
    macs = count_module_macs(model, batch)
    params = {p: sum(t.numel() for t in getattr(model, p).parameters()) for p in PARTS}
    params['total'] = sum(t.numel() for t in model.parameters())
    per_part = {p: macs.get(p, 0) for p in PARTS}
    per_part['total'] = macs['']
    # the backbone runs once per branch on maps of the same grid: half its count is one map
    return {'params': params, 'macs': per_part, 'backbone_per_map': per_part['backbone_2d'] // 2,
            'grid': [nx, ny], 'num_pillars': min(num_pillars, nx * ny), 'name': cfg.MODEL.NAME}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', required=True)
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='config overrides: KEY VALUE ... (up to the next --flag)')
    parser.add_argument('--num_pillars', type=int, default=512, help='non-empty pillars per branch (default 512)')
    parser.add_argument('--markdown', action='store_true', help='print one markdown table row')
    args = parse_tool_args(parser, argv)
    cfg = cfg_from_yaml_file(args.cfg_file)
    if args.set_cfgs:
        cfg_from_list(args.set_cfgs, cfg)
    cost = model_cost(cfg, args.num_pillars)
    g = 1e9
    if args.markdown:
        m, p = cost['macs'], cost['params']
        print(f"| {args.cfg_file} | {cost['grid'][0]}x{cost['grid'][1]} | {p['total'] / 1e6:.2f} M | "
              f"{cost['backbone_per_map'] / g:.3f} | {m['backbone_2d'] / g:.3f} | {m['vfe'] / g:.3f} | "
              f"{m['neck'] / g:.3f} | {m['head'] / g:.3f} | {m['total'] / g:.3f} |")
        return cost
    print(f"config: {args.cfg_file} ({cost['name']}), grid {cost['grid'][0]} x {cost['grid'][1]}, "
          f"{cost['num_pillars']} pillars per branch")
    print(f"{'part':<14}{'params (M)':>12}{'GMACs (pair)':>14}")
    for part in PARTS + ('total',):
        print(f"{part:<14}{cost['params'][part] / 1e6:>12.3f}{cost['macs'][part] / g:>14.4f}")
    print(f"backbone per BEV map: {cost['backbone_per_map'] / g:.4f} GMACs")
    return cost


if __name__ == '__main__':
    run_main(main)
