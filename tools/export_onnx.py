"""Export a tracker network to ONNX (batch 1, fixed pillar budget) and check it against PyTorch.

    python tools/export_onnx.py --cfg_file cfgs/kitti_models/pillartrack_car.yaml --ckpt CKPT
    python tools/export_onnx.py --cfg_file ... --out output/onnx/model.onnx --pillar_budget 4096

The file goes to ``--out`` (``--output``), by default ``output/onnx/<config folder>/<config name>.onnx``
under the current folder (the clone you run it from, as the README's next command,
``tools/test.py --set TEST.ONNX_FILE output/onnx/...``, reads it), never into the installed package.

Needs the ``onnx`` extra (onnx, onnxruntime). The graph's inputs and outputs are described in
``pcdet_sot/inference/onnx_export.py``; track with it through ``--set TEST.BACKEND onnx
TEST.ONNX_FILE <the printed .onnx path>`` (tools/test.py) or ``build_tracker(..., backend='onnx')``.

Parity: ``--samples`` pairs from the real KITTI scan ``velodyne/0000/000000.bin`` (template = the
Van of frame 0, search centre = its centre moved by up to +-1 m) run through ONNX Runtime and
through the model's own forward; the max abs differences of box centre, heading and score are
printed, and the command fails when the centre differs by more than ``--tol`` metres. Without
``--ckpt`` the weights are random, with the zero-initialised output layers filled with noise
(:func:`pcdet_sot.inference.parity.randomize_untrained_layers`) so that the check sees the whole
network. Without the KITTI scan, random pillars of the config's shapes are used (up to
``DATA_PROCESSOR.MAX_POINTS_PER_VOXEL`` points per pillar: the graph takes what the tracker feeds it).
"""
import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import pcdet_sot  # noqa: F401, I001  (first: the OpenMP wait policy before torch loads, pcdet_sot/utils/threads.py)
import torch

from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file, set_experiment_names
from pcdet_sot.datasets import KittiTrackingDataset
from pcdet_sot.inference.onnx_export import default_pillar_budget, export_onnx
from pcdet_sot.inference.onnx_runner import OnnxRunner
from pcdet_sot.inference.parity import jittered_samples, randomize_untrained_layers, runner_parity
from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch
from pcdet_sot.datasets.processor.pair import BRANCHES
from pcdet_sot.tracking.builder import build_model, build_processor

from tool_utils import KITTI_TRAINING, parse_tool_args, run_main


def kitti_samples(cfg, root, count, seed=0):
    """``count`` test-mode samples from the real scan (None when it is absent)."""
    if not (Path(root) / 'velodyne' / '0000' / '000000.bin').is_file():
        return None
    data_cfg = copy.deepcopy(cfg.DATA_CONFIG)
    data_cfg.SPLITS = {'test': [0]}
    frames = KittiTrackingDataset(data_cfg, 'test', root_path=root)
    ann = frames.get_frame('0000', 0)
    box = ann['boxes'][list(ann['names']).index('Van')]
    return jittered_samples(build_processor(cfg.DATA_CONFIG), frames.get_points('0000', 0), box, count, seed)


def random_samples(cfg, count, seed=0):
    """Samples of random pillars, for machines without the KITTI scan: the config's pillar shape
    (``MAX_POINTS_PER_VOXEL`` points of ``NUM_POINT_FEATURES``), as the tracker's samples."""
    from pcdet_sot.datasets.processor.pillarize import data_info_from_config

    info = data_info_from_config(cfg.DATA_CONFIG)
    max_points = int(cfg.DATA_CONFIG.DATA_PROCESSOR.MAX_POINTS_PER_VOXEL)
    samples = []
    for k in range(count):
        batch = random_pair_batch(info, num_pillars=64, max_points=max_points, seed=seed + k)
        sample = {b: {'voxels': batch[b]['voxels'].numpy(), 'voxel_num_points': batch[b]['voxel_num_points'].numpy(),
                      'voxel_coords': batch[b]['voxel_coords'][:, 1:].numpy()} for b in BRANCHES}
        sample.update(template_size=batch['template_size'][0].numpy(), search_center=np.zeros(3, np.float32),
                      search_heading=np.float32(0.0))
        samples.append(sample)
    return samples


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', required=True)
    parser.add_argument('--ckpt', default=None, help='checkpoint (default: random weights, see above)')
    parser.add_argument('--out', '--output', dest='output', default=None,
                        help='the .onnx file (default: output/onnx/<EXP_GROUP_PATH>/<TAG>.onnx under the '
                             'current folder)')
    parser.add_argument('--pillar_budget', type=int, default=None,
                        help='pillars per branch (default: min(MAX_NUMBER_OF_VOXELS test, nx * ny))')
    parser.add_argument('--samples', type=int, default=8, help='pairs for the parity check (0: skip it)')
    parser.add_argument('--tol', type=float, default=1e-3, help='max box-centre difference in metres')
    parser.add_argument('--threads', type=int, default=None, help='ONNX Runtime / torch threads')
    parser.add_argument('--root', type=Path, default=KITTI_TRAINING, help='KITTI tracking training folder')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='config overrides: KEY VALUE ... (up to the next --flag)')
    args = parse_tool_args(parser, argv)

    cfg = cfg_from_yaml_file(args.cfg_file)
    set_experiment_names(cfg, args.cfg_file)
    if args.set_cfgs:
        cfg_from_list(args.set_cfgs, cfg)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model = build_model(cfg, args.ckpt, device=torch.device('cpu'))
    if args.ckpt is None:
        randomize_untrained_layers(model, seed=args.seed)
    output = Path(args.output) if args.output else Path('output') / 'onnx' / cfg.EXP_GROUP_PATH / f'{cfg.TAG}.onnx'
    output.parent.mkdir(parents=True, exist_ok=True)
    samples = kitti_samples(cfg, args.root, max(args.samples, 1), args.seed) if args.samples else None
    source = 'KITTI scan 0000/000000' if samples is not None else 'random pillars'
    if samples is None:
        samples = random_samples(cfg, max(args.samples, 1), args.seed)

    start = time.perf_counter()
    budget = export_onnx(model, cfg.DATA_CONFIG, output, pillar_budget=args.pillar_budget, sample=samples[0])
    print(f'exported {output} ({output.stat().st_size / 1e6:.1f} MB, pillar budget {budget} per branch, '
          f'default {default_pillar_budget(cfg.DATA_CONFIG)}) in {time.perf_counter() - start:.1f} s')
    if not args.samples:
        return {'output': str(output), 'pillar_budget': budget}
    runner = OnnxRunner(output, num_threads=args.threads)
    diff = runner_parity(model, runner, samples)
    print(f"parity on {len(samples)} pairs ({source}): max |d centre| {diff['centre']:.2e} m, "
          f"|d heading| {diff['heading']:.2e} rad, |d score| {diff['score']:.2e}, "
          f"has_foreground agrees on {100 * diff['foreground_agree']:.0f}%")
    result = {'output': str(output), 'pillar_budget': budget, 'parity': diff, 'source': source}
    if diff['centre'] > args.tol:
        sys.exit(f"ONNX parity failed: box centres differ by {diff['centre']:.3e} m > --tol {args.tol}")
    return result


if __name__ == '__main__':
    run_main(main)
