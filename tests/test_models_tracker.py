"""Tracker3DTemplate / PillarTrack / SMAT: building by NAME, --set swaps, forward contract,
checkpoint loading, and overfitting one training pair."""
import logging

import pytest
import torch

from pcdet_sot.config import ConfigError, cfg_from_list, cfg_from_yaml_file
from pcdet_sot.datasets.processor.pillarize import data_info_from_config
from pcdet_sot.models import build_network
from pcdet_sot.models.backbones_2d import PVTv2Siamese
from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch
from pcdet_sot.models.trackers import SMAT, PillarTrack, Tracker3DTemplate
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.registry import get_module
from pcdet_sot.utils.checkpoint import checkpoint_state, save_checkpoint

SMALL = 'cfgs/synthetic_models/pillartrack_small_car.yaml'


def small_cfg(*overrides):
    cfg = cfg_from_yaml_file(SMALL)
    if overrides:
        cfg_from_list(list(overrides), cfg)
    return cfg


def build(cfg):
    return build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG))


def test_registered_trackers():
    assert get_module('TRACKER', 'PillarTrack') is PillarTrack and get_module('TRACKER', 'SMAT') is SMAT
    assert issubclass(PillarTrack, Tracker3DTemplate) and issubclass(SMAT, Tracker3DTemplate)
    assert Tracker3DTemplate.module_topology == ['vfe', 'map_to_bev', 'backbone_2d', 'neck', 'head']


def test_set_swaps_vfe_and_depths():
    model = build(small_cfg())
    assert type(model) is PillarTrack and type(model.vfe) is PyramidPillarVFE
    assert model.vfe.pfn_layers[0].linear.in_features == 40
    assert [len(s) for s in model.backbone_2d.stages] == [3, 1, 1, 1]
    swapped = build(small_cfg('MODEL.VFE.NAME', 'PillarVFE', 'MODEL.BACKBONE_2D.DEPTHS', '[3,4,6,3]'))
    assert type(swapped.vfe) is PillarVFE and swapped.vfe.pfn_layers[0].linear.in_features == 10
    assert [len(s) for s in swapped.backbone_2d.stages] == [3, 4, 6, 3]
    smat = build(cfg_from_yaml_file('cfgs/synthetic_models/smat_small_car.yaml'))
    assert type(smat) is SMAT and type(smat.vfe) is PillarVFE
    assert [len(s) for s in smat.backbone_2d.stages] == [3, 4, 6, 3]


def test_model_info_passed_between_modules():
    cfg = small_cfg()
    model = build(cfg)
    assert isinstance(model.backbone_2d, PVTv2Siamese)
    assert model.backbone_2d.patch_embeds[0].proj.in_channels == model.map_to_bev.num_bev_features == 32
    assert [c.in_channels for c in model.neck.lateral_convs] == [32, 64, 128, 256]
    assert model.head.input_proj.in_channels == 4 * model.neck.num_channels
    assert model.module_list == [model.vfe, model.map_to_bev, model.backbone_2d, model.neck, model.head]
    with pytest.raises(ValueError, match='NUM_BEV_FEATURES=64 but the VFE outputs 32'):
        build(small_cfg('MODEL.MAP_TO_BEV.NUM_BEV_FEATURES', '64'))
    with pytest.raises(ConfigError, match="unknown VFE 'PyramidVFE'.*PyramidPillarVFE"):  # refused with the config
        build(small_cfg('MODEL.VFE.NAME', 'PyramidVFE'))
    with pytest.raises(KeyError, match='grid_size'):
        build_network(cfg.MODEL, {'point_cloud_range': [0] * 6, 'voxel_size': [1, 1, 1], 'num_point_features': 4})


def test_forward_contract_train_and_eval():
    cfg = small_cfg()
    info = data_info_from_config(cfg.DATA_CONFIG)
    model = build(cfg).train()
    batch = random_pair_batch(info, batch_size=2, num_pillars=20, max_points=4)
    loss, tb_dict, disp_dict = model(batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and tb_dict['loss'] == pytest.approx(loss.item())
    for branch in ('template', 'search'):
        assert batch[branch]['pillar_features'].shape == (40, 32)
        assert batch[branch]['spatial_features'].shape == (2, 32, 32, 32)
        assert [f.shape[-1] for f in batch[branch]['multi_scale_features']] == [8, 4, 2, 1]
    assert [tuple(f.shape) for f in batch['fused_features']] == [(2, 64, s, s) for s in (8, 4, 2, 1)]
    model.eval()
    with torch.no_grad():
        out = model(random_pair_batch(info, batch_size=3, num_pillars=20, max_points=4))
    assert out['pred_boxes'].shape == (3, 7) and out['pred_scores'].shape == (3,)
    assert out['has_foreground'].dtype == torch.bool and out['has_foreground'].shape == (3,)
    torch.testing.assert_close(out['pred_boxes'][:, 3:6], out['template_size'])
    with pytest.raises(KeyError, match='template'):
        model({'batch_size': 1, 'search': {}})


def test_backbone_weights_shared_by_both_branches():
    cfg = small_cfg()
    info = data_info_from_config(cfg.DATA_CONFIG)
    model = build(cfg).eval()
    batch = random_pair_batch(info, batch_size=1, num_pillars=30, max_points=4)
    batch['template'] = {k: v.clone() if torch.is_tensor(v) else v for k, v in batch['search'].items()}
    with torch.no_grad():
        model(batch)
    for t_map, s_map in zip(batch['template']['multi_scale_features'], batch['search']['multi_scale_features']):
        torch.testing.assert_close(t_map, s_map)


def test_load_params_reports_missing_unexpected_and_mismatched(tmp_path, caplog):
    model = build(small_cfg())
    ckpt = save_checkpoint(checkpoint_state(model, epoch=3, it=120), tmp_path / 'checkpoint_epoch_3.pth')
    same = build(small_cfg())
    with caplog.at_level(logging.INFO):
        report = same.load_params_from_file(ckpt, logging.getLogger('t'), to_cpu=True)
    assert report['missing'] == report['unexpected'] == report['shape_mismatch'] == []
    assert report['loaded'] == len(model.state_dict())
    for key, val in model.state_dict().items():
        assert torch.equal(same.state_dict()[key], val), key

    other = build(small_cfg('MODEL.VFE.NAME', 'PillarVFE', 'MODEL.BACKBONE_2D.DEPTHS', '[3,2,1,1]'))
    caplog.clear()
    with caplog.at_level(logging.INFO):
        report = other.load_params_from_file(ckpt, logging.getLogger('t'), to_cpu=True)
    assert report['shape_mismatch'] == ['vfe.pfn_layers.0.linear.weight: checkpoint (32, 40) vs model (32, 10)']
    assert report['missing'] and all(k.startswith('backbone_2d.stages.1.1.') for k in report['missing'])
    assert report['unexpected'] == []
    assert 'shape_mismatch keys: vfe.pfn_layers.0.linear.weight' in caplog.text
    assert 'missing keys: backbone_2d.stages.1.1.' in caplog.text
    torch.testing.assert_close(other.head.dec_cls.weight, model.head.dec_cls.weight)  # the rest was loaded

    smaller = build(small_cfg('MODEL.BACKBONE_2D.DEPTHS', '[2,1,1,1]'))
    report = smaller.load_params_from_file(ckpt, logging.getLogger('t'), to_cpu=True)
    assert report['missing'] == [] and all(k.startswith('backbone_2d.stages.0.2.') for k in report['unexpected'])
    with pytest.raises(RuntimeError, match='does not match'):
        smaller.load_params_from_file(ckpt, logging.getLogger('t'), to_cpu=True, strict=True)
    with pytest.raises(FileNotFoundError):
        smaller.load_params_from_file(tmp_path / 'nope.pth', logging.getLogger('t'))


def test_load_params_with_optimizer(tmp_path):
    cfg = small_cfg()
    info = data_info_from_config(cfg.DATA_CONFIG)
    model = build(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    loss, _, _ = model(random_pair_batch(info, 1, 20, 4))
    loss.backward()
    opt.step()
    ckpt = save_checkpoint(checkpoint_state(model, opt, epoch=5, it=77), tmp_path / 'checkpoint_epoch_5.pth')
    fresh = build(cfg)
    fresh_opt = torch.optim.AdamW(fresh.parameters(), lr=1e-3)
    assert fresh.load_params_with_optimizer(ckpt, to_cpu=True, optimizer=fresh_opt) == (5, 77)
    assert fresh_opt.state_dict()['state'][0]['step'] == opt.state_dict()['state'][0]['step']
    torch.testing.assert_close(fresh.vfe.pfn_layers[0].linear.weight, model.vfe.pfn_layers[0].linear.weight)
    with pytest.raises(RuntimeError, match='does not match'):
        build(small_cfg('MODEL.BACKBONE_2D.DEPTHS', '[2,1,1,1]')).load_params_with_optimizer(ckpt, to_cpu=True)


def test_overfits_one_training_pair():
    """The loss of one fixed pair falls below 10% of its start within 200 AdamW steps."""
    torch.manual_seed(0)
    cfg = small_cfg('MODEL.BACKBONE_2D.DROP_PATH_RATE', '0.0')
    info = data_info_from_config(cfg.DATA_CONFIG)
    model = build(cfg).train()
    batch = random_pair_batch(info, batch_size=1, num_pillars=48, max_points=8, seed=1)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    first = None
    for step in range(200):
        loss, _, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        if loss.item() < 0.1 * first:
            break
    assert loss.item() < 0.1 * first, f'loss {loss.item():.3f} after {step + 1} steps, started at {first:.3f}'
