"""t-SNE of backbone stage features of search samples, two (or more) checkpoints side by side
(the paper's stage-4 t-SNE figure).

    python tools/analysis/tsne_features.py \\
        --cfg_file cfgs/synthetic_models/smat_small_car.yaml cfgs/synthetic_models/pillartrack_small_car.yaml \\
        --ckpt smat.pth pillartrack.pth --names "[3,4,6,3]" "[3,1,1,1]" \\
        --stage 4 --color_by class --categories Car Pedestrian Van Cyclist --output docs/figures/tsne.png

Search samples are search areas (the config's ``POINT_CLOUD_RANGE``) centred on test objects
with at least ``--min_points`` points in the box, ``--num_samples`` per category, drawn with
``--seed`` from the data of the first config; every checkpoint sees the same ones (each crops
and pillarizes them with its own config). ``--color_by class``: one colour per category of
``--categories``; ``--color_by foreground``: objects of the config's category against
background areas of the same scans (1-2 range extents away, no labelled object inside).

Each sample's feature is the search branch's stage-``--stage`` map (1-4) of the backbone,
averaged over the central cells (``--pool center``, where the object is) or the whole map
(``--pool mean``). The PNG has one panel per checkpoint; ``<output>.json`` holds the
silhouette scores of the labels in the feature space and in the 2-D embedding (higher:
better separated clusters).
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import matplotlib  # noqa: E402

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from pcdet_sot.datasets import build_dataloader  # noqa: E402
from pcdet_sot.tracking.analysis import (background_samples, check_checkpoint_args, load_cfg, checkpoint_labels, object_samples,  # noqa: E402
                                         pillar_branch, run_branch, search_area)
from pcdet_sot.tracking.builder import build_model  # noqa: E402
from tool_utils import parse_tool_args, run_main  # noqa: E402


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', nargs='+', required=True, help='model config per checkpoint (or one for all)')
    parser.add_argument('--ckpt', nargs='+', required=True)
    parser.add_argument('--names', nargs='+', default=None, help='panel titles (default: from the checkpoint paths)')
    parser.add_argument('--stage', type=int, default=4, help='backbone stage, 1-based')
    parser.add_argument('--color_by', choices=('class', 'foreground'), default='class')
    parser.add_argument('--categories', nargs='+', default=None,
                        help="--color_by class: the categories (default: Car Pedestrian Van Cyclist)")
    parser.add_argument('--num_samples', type=int, default=150, help='per category / per group')
    parser.add_argument('--min_points', type=int, default=10)
    parser.add_argument('--pool', choices=('center', 'mean'), default='center')
    parser.add_argument('--perplexity', type=float, default=30.0)
    parser.add_argument('--split', default=None, help='default: DATA_SPLIT.test of the first config')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--output', required=True, help='PNG path; the scores go to the same path with .json')
    parser.add_argument('--dpi', type=int, default=70)
    parser.add_argument('--set', dest='set_cfgs', nargs=argparse.REMAINDER, default=None,
                        help='config overrides: KEY VALUE ... (up to the next --flag)')
    args = parse_tool_args(parser, argv)
    check_checkpoint_args(parser, args)
    return args


def test_dataset(cfg, split, category=None):
    """The test-mode ``SOTDatasetTemplate`` of ``cfg`` (``category``: another class of its data)."""
    data_cfg = cfg.DATA_CONFIG
    if category is not None:
        data_cfg = type(data_cfg)(dict(data_cfg, CATEGORY=category))
    return build_dataloader(data_cfg, batch_size=1, dist=False, training=False, split=split)[0]


def draw_samples(cfg, args):
    """The search samples (from the first config's data) and their labels."""
    rng = np.random.default_rng(args.seed)
    if args.color_by == 'class':
        samples = []
        for category in args.categories or ['Car', 'Pedestrian', 'Van', 'Cyclist']:
            proc = test_dataset(cfg, args.split, category)
            found = object_samples(proc, proc.tracklets, args.num_samples, rng, args.min_points)
            if not found:
                raise ValueError(f'no {category} test object with >= {args.min_points} points in '
                                 f'{cfg.DATA_CONFIG.DATA_PATH}')
            samples += found
    else:
        proc = test_dataset(cfg, args.split)
        fg = object_samples(proc, proc.tracklets, args.num_samples, rng, args.min_points)
        bg = background_samples(proc, fg, rng, args.min_points)
        for s in fg:
            s.label = 'foreground'
        samples = fg + bg
    if len({s.label for s in samples}) < 2:
        raise ValueError(f't-SNE colouring needs two labels, got only {sorted({s.label for s in samples})}')
    return samples, proc.frame_dataset


def pool_map(fmap, pool):
    """(B, C, H, W) -> (B, C): mean of the central 1-2 cells per side, or of the whole map."""
    if pool == 'mean':
        return fmap.mean(axis=(2, 3))
    h, w = fmap.shape[2:]
    return fmap[:, :, (h - 1) // 2:h // 2 + 1, (w - 1) // 2:w // 2 + 1].mean(axis=(2, 3))


def stage_features(model, processor, frame_dataset, samples, stage, pool, chunk=16):
    """``(len(samples), C_stage)`` pooled stage features of the search branch."""
    num_stages = len(model.backbone_2d.num_channels_per_level)
    if not 1 <= stage <= num_stages:
        raise ValueError(f'--stage must be in 1..{num_stages}, got {stage}')
    out = []
    for start in range(0, len(samples), chunk):
        group = samples[start:start + chunk]
        points = [search_area(processor, frame_dataset.get_points(s.seq, s.frame), s.center) for s in group]
        branch = run_branch(model, pillar_branch(processor, points))
        out.append(pool_map(branch['multi_scale_features'][stage - 1].numpy(), pool))
    return np.concatenate(out)


def embed(features, labels, perplexity, seed):
    from sklearn.manifold import TSNE
    from sklearn.metrics import silhouette_score

    n = len(features)
    emb = TSNE(n_components=2, perplexity=min(perplexity, (n - 1) / 3.0), init='pca', random_state=seed).fit_transform(
        features)
    return emb, float(silhouette_score(features, labels)), float(silhouette_score(emb, labels))


def main(argv=None):
    args = parse_args(argv)
    cfg_files = args.cfg_file * len(args.ckpt) if len(args.cfg_file) == 1 else args.cfg_file
    names = args.names or checkpoint_labels(args.ckpt)
    cfgs = [load_cfg(c, args.set_cfgs) for c in cfg_files]
    samples, frame_dataset = draw_samples(cfgs[0], args)
    labels = np.array([s.label for s in samples])
    order = list(dict.fromkeys(labels))
    fig, axes = plt.subplots(1, len(cfgs), figsize=(4.6 * len(cfgs), 4.4), squeeze=False)
    scores = {}
    for ax, name, cfg, cfg_file, ckpt in zip(axes[0], names, cfgs, cfg_files, args.ckpt):
        model = build_model(cfg, ckpt, device='cpu')
        features = stage_features(model, test_dataset(cfg, args.split).processor, frame_dataset, samples, args.stage, args.pool)
        emb, sil_feat, sil_emb = embed(features, labels, args.perplexity, args.seed)
        scores[name] = {'ckpt': str(ckpt), 'cfg_file': str(cfg_file),
                        'feature_dim': int(features.shape[1]), 'silhouette_features': sil_feat,
                        'silhouette_embedding': sil_emb}
        for i, label in enumerate(order):
            pick = labels == label
            ax.scatter(emb[pick, 0], emb[pick, 1], s=6, color=plt.cm.tab10(i), label=f'{label} ({pick.sum()})')
        ax.set_title(f'{name}: stage {args.stage}\nsilhouette {sil_feat:.2f} (features), {sil_emb:.2f} (t-SNE)',
                     fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=args.dpi)
    plt.close(fig)
    report = {'stage': args.stage, 'pool': args.pool, 'color_by': args.color_by, 'seed': args.seed,
              'labels': {label: int((labels == label).sum()) for label in order}, 'models': scores,
              'figure': str(out)}
    out.with_suffix('.json').write_text(json.dumps(report, indent=2))
    for name, s in scores.items():
        print(f"{name}: stage {args.stage} silhouette {s['silhouette_features']:.3f} (features), "
              f"{s['silhouette_embedding']:.3f} (t-SNE), {s['feature_dim']} channels")
    print(f'figure: {out}')
    return report


if __name__ == '__main__':
    run_main(main)
