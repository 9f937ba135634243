"""Histograms of the VFE input channels under scaling / translation / rotation (the paper's
PFE vs PE-PFE figure).

    python tools/analysis/vfe_histograms.py --cfg_file cfgs/synthetic_models/pillartrack_small_car.yaml \\
        --ckpt CKPT --output docs/figures/vfe_car

Search areas centred on test objects (``--num_samples`` random frames with at least
``--min_points`` points in the box) are pillarized with the config's grid, as is, scaled by
``--scale``, translated by ``--translation`` (x, y, z in metres) and rotated by ``--rotation``
degrees, each about the search centre (x, y) and the LiDAR height (z = 0). The per-point
features that enter the PFN are collected for the points inside the object's box
(``--region object``) or all points (``--region search``): the 10 PFE channels
(``PillarVFE.point_features``) and the 40 PE-PFE channels (``PyramidPillarVFE``, ``BITS`` of
the config or 3). With ``--ckpt``, the pillar features the trained VFE outputs are shown too.

Writes ``<output>_pfe.png`` (one panel per PFE channel), ``<output>_pepfe.png`` (one per PE-PFE
channel), ``<output>_summary.png`` (per perturbation: all PFE values vs all PE-PFE values) and
``<output>.json``: per perturbation and encoding the mean, over the channels that vary, of the
total-variation distance between the channel's histogram (50 bins over the range of both) and
the unperturbed one (0: same distribution, 1: disjoint). The pyramid code is an invertible
function of each PFE channel, so these are shifts of the marginal sub-channels the PFN sees,
not of the information they carry.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
from easydict import EasyDict

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import matplotlib  # noqa: E402

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file  # noqa: E402
from pcdet_sot.datasets import build_dataloader  # noqa: E402
from pcdet_sot.datasets.processor import crop_axis_aligned, data_info_from_config  # noqa: E402
from pcdet_sot.models.vfe.pillar_vfe import PillarVFE  # noqa: E402
from pcdet_sot.models.vfe.pyramid_pillar_vfe import PyramidPillarVFE  # noqa: E402
from pcdet_sot.tracking.analysis import object_samples, pillar_branch, run_branch  # noqa: E402
from pcdet_sot.tracking.builder import build_model  # noqa: E402
from pcdet_sot.tracking.perturbation import SimilarityTransform  # noqa: E402
from pcdet_sot.utils.box_utils import points_in_box  # noqa: E402
from tool_utils import parse_tool_args, run_main  # noqa: E402

COLORS = {'original': 'black', 'scale': 'tab:orange', 'translation': 'tab:green', 'rotation': 'tab:purple'}
NUM_BINS = 50


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', required=True)
    parser.add_argument('--ckpt', default=None, help='also show the pillar features of this trained VFE')
    parser.add_argument('--output', required=True, help='output prefix: <output>_pfe.png, ... , <output>.json')
    parser.add_argument('--num_samples', type=int, default=64, help='object frames (search areas)')
    parser.add_argument('--min_points', type=int, default=20, help='points an object box must hold')
    parser.add_argument('--scale', type=float, default=1.2)
    parser.add_argument('--translation', type=float, nargs=3, default=[1.2, 0.0, 0.0], metavar=('X', 'Y', 'Z'))
    parser.add_argument('--rotation', type=float, default=45.0, help='degrees about +z')
    parser.add_argument('--region', choices=('object', 'search'), default='object')
    parser.add_argument('--split', default=None, help='default: DATA_SPLIT.test of the config')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--max_values', type=int, default=200000, help='points kept per condition (random subset)')
    parser.add_argument('--dpi', type=int, default=60)
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='config overrides: KEY VALUE ... (up to the next --flag)')
    return parse_tool_args(parser, argv)


def channel_names(vfe):
    """Names of the per-point channels of a PillarVFE (before its encoding)."""
    raw = ['x', 'y', 'z', 'r'] + [f'f{i}' for i in range(4, vfe.num_raw_features)]
    names = (raw if vfe.use_absolute_xyz else raw[3:]) + ['x_m', 'y_m', 'z_m', 'x_c', 'y_c', 'z_c']
    return names + (['dist'] if vfe.with_distance else [])


def pyramid_names(names, bits):
    levels = [f'q{2 ** (bits - i)}' for i in range(bits)] + ['res']
    return [f'{n}:{lv}' for n in names for lv in levels]


def build_encoders(cfg):
    """(PFE, PE-PFE) point-feature encoders on the config's grid (no weights are involved)."""
    info = data_info_from_config(cfg.DATA_CONFIG)
    base = EasyDict(dict(cfg.MODEL.VFE))
    args = (info['num_point_features'], info['voxel_size'], info['point_cloud_range'])
    pfe = PillarVFE(EasyDict(dict(base, NAME='PillarVFE')), *args)
    pepfe = PyramidPillarVFE(EasyDict(dict(base, NAME='PyramidPillarVFE', BITS=int(base.get('BITS', 3)))), *args)
    return pfe, pepfe


def conditions(args):
    return {'original': SimilarityTransform(),
            'scale': SimilarityTransform(scale=args.scale),
            'translation': SimilarityTransform(translation=tuple(args.translation)),
            'rotation': SimilarityTransform(rotation=float(np.deg2rad(args.rotation)))}


def collect(processor, samples, transform, encoders, region, model=None, chunk=8):
    """Per encoder the ``(N, C)`` features of the selected valid points (and ``'pillar'``: the
    trained VFE's ``(M, C)`` outputs of the pillars holding them, when ``model`` is given);
    ``chunk`` search areas are pillarized at a time (the 40-channel features are large)."""
    pcr = np.asarray(processor.point_cloud_range, dtype=np.float64)
    parts = {}
    for start in range(0, len(samples), chunk):
        group = samples[start:start + chunk]
        points = [crop_axis_aligned(transform.apply_points(s.points), pcr[:3], pcr[3:]) for s in group]
        boxes = transform.apply_boxes(np.stack([s.gt_box for s in group]))
        branch = pillar_branch(processor, points)
        voxels = branch['voxels'].numpy()
        mask = np.arange(voxels.shape[1])[None] < branch['voxel_num_points'].numpy()[:, None]
        if region == 'object':
            sample_of = branch['voxel_coords'][:, 0].numpy()
            for b, box in enumerate(boxes):
                rows = np.flatnonzero(sample_of == b)
                inside = points_in_box(voxels[rows].reshape(-1, voxels.shape[2]), box)
                mask[rows] &= inside.reshape(len(rows), -1)
        for name, enc in encoders.items():
            features, _ = enc.point_features(dict(branch))
            parts.setdefault(name, []).append(features.numpy()[mask])
        if model is not None:
            pillars = run_branch(model, dict(branch), upto='vfe')['pillar_features'].numpy()
            parts.setdefault('pillar', []).append(pillars[mask.any(axis=1)])
    return {name: np.concatenate(p) for name, p in parts.items()}


def tv_distance(a, b, bins=NUM_BINS):
    """Total-variation distance of two samples' histograms on shared bins; None when both
    samples hold one and the same value (a channel that never varies carries no shift)."""
    lo, hi = float(min(a.min(), b.min())), float(max(a.max(), b.max()))
    if hi <= lo:
        return None
    pa, _ = np.histogram(a, bins=bins, range=(lo, hi))
    pb, _ = np.histogram(b, bins=bins, range=(lo, hi))
    return 0.5 * float(np.abs(pa / pa.sum() - pb / pb.sum()).sum())


def mean_shift(original, perturbed):
    """Mean :func:`tv_distance` over the channels that vary (in either sample)."""
    tvs = [tv_distance(original[:, c], perturbed[:, c]) for c in range(original.shape[1])]
    tvs = [t for t in tvs if t is not None]
    return float(np.mean(tvs)) if tvs else 0.0


def plot_channels(values, names, ncols, path, title, dpi):
    nrows = int(np.ceil(len(names) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.4 * ncols, 1.6 * nrows), squeeze=False)
    for c, ax in enumerate(axes.flat):
        if c >= len(names):
            ax.axis('off')
            continue
        lo = min(v[:, c].min() for v in values.values())
        hi = max(v[:, c].max() for v in values.values())
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, NUM_BINS + 1)
        for cond, v in values.items():
            ax.hist(v[:, c], bins=bins, density=True, histtype='step', color=COLORS[cond], label=cond)
        ax.set_xlim(bins[0], bins[-1])
        ax.set_title(names[c], fontsize=8)
        ax.tick_params(labelsize=6)
        ax.locator_params(axis='x', nbins=4)
        ax.set_yticks([])
    axes.flat[0].legend(fontsize=6)
    fig.suptitle(title, fontsize=10)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.3 / height, top=1 - 0.55 / height, hspace=0.6, wspace=0.15)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_summary(per_condition, shifts, path, title, dpi):
    has_pillar = 'pillar' in next(iter(per_condition.values()))
    nrows = 2 if has_pillar else 1
    fig, axes = plt.subplots(nrows, len(per_condition), figsize=(3.2 * len(per_condition), 2.4 * nrows),
                             squeeze=False)
    bins = np.linspace(-4.0, 4.0, 81)
    for j, (cond, vals) in enumerate(per_condition.items()):
        ax = axes[0, j]
        ax.hist(np.clip(vals['pfe'].ravel(), -4, 4), bins=bins, density=True, histtype='stepfilled', color='red',
                alpha=0.5, label='PFE')
        ax.hist(np.clip(vals['pepfe'].ravel(), -4, 4), bins=bins, density=True, histtype='stepfilled',
                color='blue', alpha=0.5, label='PE-PFE')
        sub = '' if cond == 'original' else f"\nTV shift PFE {shifts[cond]['pfe']:.3f} / PE-PFE {shifts[cond]['pepfe']:.3f}"
        ax.set_title(cond + sub, fontsize=8)
        ax.tick_params(labelsize=6)
        if has_pillar:
            ax = axes[1, j]
            ax.hist(vals['pillar'].ravel(), bins=60, density=True, histtype='stepfilled', color='gray')
            sub = '' if cond == 'original' else f"\nTV shift {shifts[cond]['pillar']:.3f}"
            ax.set_title('trained VFE output' + sub, fontsize=8)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.04, right=0.98, bottom=0.08, top=1 - 0.75 / fig.get_figheight(), hspace=0.7,
                        wspace=0.2)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def analyse(args):
    """Samples, per-condition features (:func:`collect`) and their shifts from the original."""
    cfg = cfg_from_yaml_file(args.cfg_file)
    if args.set_cfgs:
        cfg_from_list(list(args.set_cfgs), cfg)
    test_set = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False, split=args.split)[0]
    rng = np.random.default_rng(args.seed)
    # a wider cut than the range, so rotated / translated points enter the range from outside
    samples = object_samples(test_set, test_set.tracklets, args.num_samples, rng, args.min_points, margin=2.0)
    if not samples:
        raise ValueError(f'no {test_set.category} object with >= {args.min_points} points in the test tracklets '
                         f'of {cfg.DATA_CONFIG.DATA_PATH}')
    pfe, pepfe = build_encoders(cfg)
    encoders = {'pfe': pfe, 'pepfe': pepfe}
    model = build_model(cfg, args.ckpt, device='cpu') if args.ckpt else None
    per_condition = {}
    for cond, transform in conditions(args).items():
        vals = collect(test_set.processor, samples, transform, encoders, args.region, model)
        for key, v in vals.items():
            if len(v) > args.max_values:
                vals[key] = v[rng.choice(len(v), args.max_values, replace=False)]
            if len(vals[key]) == 0:
                raise ValueError(f'{cond}: no {args.region} points left in the range; lower the perturbation')
        per_condition[cond] = vals
    shifts = {cond: {key: mean_shift(per_condition['original'][key], v) for key, v in vals.items()}
              for cond, vals in per_condition.items() if cond != 'original'}
    return dict(test_set=test_set, samples=samples, encoders=encoders, model=model,
                per_condition=per_condition, shifts=shifts)


def main(argv=None):
    args = parse_args(argv)
    result = analyse(args)
    test_set, samples, model = result['test_set'], result['samples'], result['model']
    pfe, pepfe = result['encoders']['pfe'], result['encoders']['pepfe']
    per_condition, shifts = result['per_condition'], result['shifts']
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = channel_names(pfe)
    label = (f'{test_set.category}, {len(samples)} search areas, {args.region} points; scale x{args.scale}, '
             f'translation {args.translation} m, rotation {args.rotation} deg')
    paths = {'pfe': f'{out}_pfe.png', 'pepfe': f'{out}_pepfe.png', 'summary': f'{out}_summary.png'}
    plot_channels({c: v['pfe'] for c, v in per_condition.items()}, names, 5, paths['pfe'],
                  f'PFE input channels ({label})', args.dpi)
    plot_channels({c: v['pepfe'] for c, v in per_condition.items()}, pyramid_names(names, pepfe.bits), pepfe.bits + 1,
                  paths['pepfe'], f'PE-PFE input channels ({label})', args.dpi)
    plot_summary(per_condition, shifts, paths['summary'], label, args.dpi)
    report = {'cfg_file': str(args.cfg_file), 'ckpt': args.ckpt, 'samples': len(samples), 'region': args.region,
              'points': {c: int(len(v['pfe'])) for c, v in per_condition.items()},
              'channels': {'pfe': names, 'pepfe': pyramid_names(names, pepfe.bits)},
              'perturbations': {'scale': args.scale, 'translation': args.translation, 'rotation_deg': args.rotation},
              'tv_shift': shifts, 'figures': paths}
    Path(f'{out}.json').write_text(json.dumps(report, indent=2))
    print(f"{'perturbation':<13}{'PFE shift':>11}{'PE-PFE shift':>14}" + (f"{'VFE output':>12}" if model else ''))
    for cond, s in shifts.items():
        print(f"{cond:<13}{s['pfe']:>11.3f}{s['pepfe']:>14.3f}" + (f"{s['pillar']:>12.3f}" if model else ''))
    print('figures: ' + ', '.join(paths.values()))
    return report


if __name__ == '__main__':
    run_main(main)
