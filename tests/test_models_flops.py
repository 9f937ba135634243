"""MAC counts: the paper's backbone table (one 64 x 64 BEV map) and tools/analysis/count_flops.py."""
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.backbones_2d import PVTv2Siamese
from pcdet_sot.models.model_utils.flops import count_module_macs
from tool_utils import load_tool


# "Blocks Number / GFLOPs" table of the paper (dims [64, 128, 320, 512], heads [1, 2, 5, 8]).
# Its figures are MACs of one map with SMAT's MLP ratios [8, 8, 4, 4] (see docs/benchmarks.md).
PAPER_TABLE = {
    (3, 4, 6, 3): 0.37, (6, 6, 2, 2): 0.38, (1, 1, 1, 1): 0.14, (2, 1, 1, 1): 0.16, (3, 1, 1, 1): 0.18,
    (4, 1, 1, 1): 0.21, (1, 2, 1, 1): 0.16, (1, 3, 1, 1): 0.18, (1, 4, 1, 1): 0.20, (1, 1, 2, 1): 0.16,
    (1, 1, 3, 1): 0.18, (1, 1, 4, 1): 0.20, (1, 1, 1, 2): 0.15, (1, 1, 1, 3): 0.17, (1, 1, 1, 4): 0.18,
}


def backbone_gmacs(depths, mlp_ratios=(8, 8, 4, 4)):
    cfg = EasyDict(NAME='PVTv2Siamese', DEPTHS=list(depths), EMBED_DIMS=[64, 128, 320, 512], NUM_HEADS=[1, 2, 5, 8],
                   MLP_RATIOS=list(mlp_ratios), SR_RATIOS=[8, 4, 2, 1])
    net = PVTv2Siamese(cfg, input_channels=64)
    macs = count_module_macs(net, {'spatial_features': torch.zeros(1, 64, 64, 64)})
    return macs[''] / 1e9, macs


@pytest.mark.parametrize('depths', list(PAPER_TABLE))
def test_backbone_macs_match_paper_table(depths):
    gmacs, _ = backbone_gmacs(depths)
    assert gmacs == pytest.approx(PAPER_TABLE[depths], abs=0.0075)


def test_headline_figures_and_mlp_ratio_convention():
    pillartrack, macs = backbone_gmacs((3, 1, 1, 1))
    smat, _ = backbone_gmacs((3, 4, 6, 3))
    assert round(pillartrack, 2) == 0.18 and round(smat, 2) == 0.37
    # the patch embeddings are part of the count (about 0.068 G, mostly the 7x7 stage-1 conv)
    embeds = sum(v for k, v in macs.items() if k.startswith('patch_embeds.') and k.count('.') == 1) / 1e9
    assert 0.06 < embeds < 0.075
    # the paper's own [8, 8, 4, 8] ratios add one wider stage-4 MLP: 0.19
    assert round(backbone_gmacs((3, 1, 1, 1), (8, 8, 4, 8))[0], 2) == 0.19


def test_attention_is_counted():
    _, macs = backbone_gmacs((1, 1, 1, 1))
    attn = macs['stages.0.0.attn']
    linear = 256 * 64 * 64 * 2 + 4 * 64 * 128   # q, proj on 16x16 tokens; kv on the 2x2 reduced map
    sr_conv = 4 * 64 * 64 * 64
    assert attn == linear + sr_conv + 2 * 256 * 4 * 64   # + Q K^T and A V


def test_count_flops_tool(capsys):
    tool = load_tool('analysis/count_flops')
    cost = tool.main(['--cfg_file', 'cfgs/synthetic_models/pillartrack_small_car.yaml', '--num_pillars', '64'])
    text = capsys.readouterr().out
    assert 'backbone per BEV map' in text and 'grid 32 x 32' in text
    m = cost['macs']
    assert cost['backbone_per_map'] * 2 == m['backbone_2d']
    assert m['total'] >= sum(m[p] for p in tool.PARTS) > 0
    assert cost['params']['total'] == sum(cost['params'][p] for p in tool.PARTS)
    swapped = tool.main(['--cfg_file', 'cfgs/synthetic_models/pillartrack_small_car.yaml', '--set',
                         'MODEL.BACKBONE_2D.DEPTHS', '[1,1,1,1]'])
    assert swapped['macs']['backbone_2d'] < m['backbone_2d']
