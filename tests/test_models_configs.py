"""Every shipped model config builds and runs forward/backward (training) and inference on CPU.

Random pillars on each config's own grid, batch 1 for training. The full-size KITTI / nuScenes
configs run with the head's 8 + 8 identical encoder / decoder layers cut to one each (every
width, the backbone, the neck and the grid stay the config's), which keeps the file fast on a
2-core CPU; PCDET_SOT_FULL_MODEL_TESTS=1 runs them at full depth. The synthetic configs always
run in full.
"""
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file
from pcdet_sot.datasets.processor.pillarize import data_info_from_config
from pcdet_sot.models import build_network
from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch

REPO = Path(__file__).resolve().parent.parent
CONFIGS = sorted(str(p.relative_to(REPO)) for d in ('kitti_models', 'synthetic_models', 'nuscenes_models')
                 for p in (REPO / 'cfgs' / d).glob('*.yaml') if not p.stem.endswith('_base'))
FULL = os.environ.get('PCDET_SOT_FULL_MODEL_TESTS') == '1'
EXPECTED = {
    'kitti_models': {'pillartrack_car', 'pillartrack_ped', 'pillartrack_van', 'pillartrack_cyc',
                     'pillartrack_car_release', 'smat_car', 'smat_ped', 'smat_van', 'smat_cyc'},
    'nuscenes_models': {'pillartrack_car', 'pillartrack_pedestrian', 'pillartrack_truck', 'pillartrack_trailer',
                        'pillartrack_bus'},
    'synthetic_models': {'pillartrack_small_car', 'pillartrack_small_ped', 'smat_small_car'},
}


def test_all_expected_configs_are_shipped():
    found = {}
    for c in CONFIGS:
        found.setdefault(Path(c).parent.name, set()).add(Path(c).stem)
    assert found == EXPECTED


@pytest.mark.parametrize('cfg_file', CONFIGS)
def test_config_forward_backward(cfg_file):
    torch.manual_seed(0)
    cfg = cfg_from_yaml_file(REPO / cfg_file)
    info = data_info_from_config(cfg.DATA_CONFIG)
    nx, ny = int(info['grid_size'][0]), int(info['grid_size'][1])
    assert info['grid_size'][2] == 1
    if not FULL and 'synthetic_models' not in cfg_file:
        cfg_from_list(['MODEL.HEAD.NUM_ENCODER_LAYERS', '1', 'MODEL.HEAD.NUM_DECODER_LAYERS', '1'], cfg)
    model = build_network(cfg.MODEL, info)
    bb = cfg.MODEL.BACKBONE_2D
    assert [len(s) for s in model.backbone_2d.stages] == list(bb.DEPTHS)
    assert [pe.proj.out_channels for pe in model.backbone_2d.patch_embeds] == list(bb.EMBED_DIMS)
    assert [s[0].mlp.fc1.out_features // s[0].mlp.fc1.in_features for s in model.backbone_2d.stages] == \
        [int(r) for r in bb.MLP_RATIOS]
    assert type(model.vfe).__name__ == cfg.MODEL.VFE.NAME and type(model).__name__ == cfg.MODEL.NAME
    assert model.head.num_proposals == cfg.MODEL.HEAD.NUM_PROPOSALS

    model.train()
    batch = random_pair_batch(info, batch_size=1, num_pillars=24, max_points=4)
    loss, tb_dict, _ = model(batch)
    assert torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    h1 = batch['fused_features'][0].shape[-1]
    assert h1 == -(-nx // 4)   # level 1 = stride 4 (ceil for grids that are not a multiple of 4)

    model.eval()
    with torch.no_grad():
        out = model(random_pair_batch(info, batch_size=2, num_pillars=12, max_points=4, seed=1))
    assert out['pred_boxes'].shape == (2, 7) and torch.isfinite(out['pred_boxes']).all()
    np.testing.assert_allclose(out['pred_boxes'][:, 3:6].numpy(), out['template_size'].numpy())
