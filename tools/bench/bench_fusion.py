"""oneDNN Graph fusion of the small models' graphs, per graph and batch (issue 18):

    python tools/bench/bench_fusion.py [--write]

The evidence for ``FUSION_MIN_BATCH`` (pcdet_sot/inference/graphs.py) and ``BLOCK_ROWS``
(pcdet_sot/inference/pfn_product.py): the shipped small Car network's backbone graph on N maps
and neck + head graph on N pairs, built unfused and fused (as every CPU runner, ``TorchRunner.fuses``),
alone; and the PFN layer's product on N rows, plain (``addmm`` and the activation) and as the
fused graph. 1 thread (what each chunk of ``track_batch`` runs on), the forms interleaved,
median ms. The fused backbone of one map is not built: torch 2.13's fusion corrupted the heap
there. The frame of one tracker is timed by tools/bench/bench_speed.py (its frame part), not here.
"""
import argparse
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import pcdet_sot  # noqa: E402, F401, I001  (first: the OpenMP wait policy before torch loads)
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file  # noqa: E402
from pcdet_sot.inference import pfn_product  # noqa: E402
from pcdet_sot.inference.graphs import FUSION_MIN_BATCH, DenseGraphs  # noqa: E402
from pcdet_sot.inference.pfn import folded_affine  # noqa: E402
from pcdet_sot.tracking.builder import build_model  # noqa: E402

from bench_gemm import time_pair  # noqa: E402
from bench_report import add_write_flag, display_path, load_stamp, publish, section  # noqa: E402
from fixtures import CAR_CFG as CFG, CAR_CKPT as CKPT  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## Small-model speed: oneDNN fusion per graph (tools/bench/bench_fusion.py)'
FRAME_SECTION = '## Small-model speed: one object, one thread (tools/bench/bench_speed.py --parts frame)'
BATCHES = (1, 2, 3, 4, 8, 16, 32, 64)
PFN_ROWS = (pfn_product.BLOCK_ROWS, 4 * pfn_product.BLOCK_ROWS)


class _Forced(DenseGraphs):
    """Every graph fused but the backbone of one map (``fuses`` without the batch threshold)."""

    def fuses(self, name, example):
        return self.fusion and not (name == 'backbone' and example.shape[0] == 1)


def graph_rows(model, calls):
    scatter = model.map_to_bev
    plain, fused = DenseGraphs(model, 'cpu', fusion=False), _Forced(model, 'cpu', fusion=True)
    rows = []
    for num in BATCHES:
        maps = torch.rand(2 * num, scatter.ny, scatter.nx, scatter.num_bev_features,
                          generator=torch.Generator().manual_seed(num)).permute(0, 3, 1, 2)
        with torch.inference_mode():
            feats = plain.backbone(model.backbone_2d, {'spatial_features': maps})['multi_scale_features']

            def backbone(graphs):
                return lambda: graphs.backbone(model.backbone_2d, {'spatial_features': maps[:num]})

            def pair(graphs):
                return lambda: graphs.pair({'template': {'multi_scale_features': [f[:num] for f in feats]},
                                            'search': {'multi_scale_features': [f[num:] for f in feats]},
                                            'template_size': torch.ones(num, 3)})

            reps = max(10, calls // num)
            b_plain, b_fused = (time_pair([backbone(plain), backbone(fused)], reps) if num > 1
                                else (time_pair([backbone(plain)], reps)[0], None))
            p_plain, p_fused = time_pair([pair(plain), pair(fused)], reps)
        b_text = (f'{1000 * b_fused:.2f} | {b_fused / b_plain:.2f}x' if b_fused is not None else 'not built | ')
        rows.append(f'| {num} | {1000 * b_plain:.2f} | {b_text} | {1000 * p_plain:.2f} | {1000 * p_fused:.2f} | '
                    f'{p_fused / p_plain:.2f}x |')
    return rows


def pfn_rows(model, calls):
    layer = model.vfe.pfn_layers[0]
    weight, bias = (t.detach().contiguous() for t in folded_affine(layer))
    rows = []
    for num in PFN_ROWS:
        x = torch.randn(num, weight.shape[1], generator=torch.Generator().manual_seed(num))
        graph = pfn_product.product_graph(layer.act, weight.shape[1], weight.shape[0])
        with torch.inference_mode():
            blocks = [x[s:s + pfn_product.BLOCK_ROWS] for s in range(0, num, pfn_product.BLOCK_ROWS)]
            t_plain, t_fused = time_pair([lambda: F.leaky_relu_(torch.addmm(bias, x, weight.t()), layer.act.negative_slope),
                                          lambda: [graph(b, weight, bias) for b in blocks]], max(10, calls // 8))
        rows.append(f'| {num} x {weight.shape[1]} -> {weight.shape[0]} | {1000 * t_plain:.2f} | {1000 * t_fused:.2f} | '
                    f'{t_fused / t_plain:.2f}x |')
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--calls', type=int, default=200, help='timed calls at batch 1 (fewer for larger batches)')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    stamp = load_stamp()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = cfg_from_yaml_file(ROOT_DIR / CFG)
    model = build_model(cfg, ROOT_DIR / CKPT, torch.device('cpu'))
    graphs, pfn = graph_rows(model, args.calls), pfn_rows(model, args.calls)
    body = (f'`{display_path(ROOT_DIR / CFG)}` with `{display_path(ROOT_DIR / CKPT)}`, 1 thread. The backbone graph '
            f'on N maps and the neck + head graph on N pairs (random maps in the scatter\'s layout), traced unfused '
            f'and with oneDNN fusion, interleaved, median ms per call; *fused / unfused* below 1 is faster fused. The '
            f'TorchScript graphs fuse from {FUSION_MIN_BATCH["backbone"]} maps and {FUSION_MIN_BATCH["neck_head"]} pairs '
            f'(`FUSION_MIN_BATCH`; under the shipped `DENSE_ENGINE: mixed` the graphs of 1-2 maps / pairs run in ONNX '
            f'Runtime instead); a frame of one object runs the backbone on 2 maps (template and search) or 1 '
            f'(template kept) and the neck + head on 1 pair. The fused backbone of one map is not built: torch 2.13\'s '
            f'fusion corrupted the heap there. Then the PFN layer (folded Linear and LeakyReLU) on N rows: `addmm` and '
            f'the activation against the fused graph of pcdet_sot/inference/pfn_product.py over blocks of '
            f'{pfn_product.BLOCK_ROWS} rows. {stamp}.')
    text = (section(body, ['>N', '>backbone unfused ms', '>backbone fused ms', '>backbone fused / unfused',
                           '>neck + head unfused ms', '>neck + head fused ms', '>neck + head fused / unfused'],
                    graphs, 'random maps', ', 1 thread')
            + '\n' + f'The frame of one tracker (its graphs in ONNX Runtime under `mixed`) is timed once, in '
                     f'`{FRAME_SECTION}`; in TorchScript, fused, its pair\'s graph is the N = 1 row above.\n'
            + '\n' + section('The PFN product, the same run.', ['rows x in -> out', '>plain ms', '>fused ms',
                                                                 '>fused / plain'], pfn, 'random rows', ', 1 thread'))
    publish(SECTION, text, write=args.write)


if __name__ == '__main__':
    run_main(main)
