"""Our PFE and scatter against the real OpenPCDet PillarVFE / PointPillarScatter (reference
tree of ../shared/reference, tests/reference_pcdet.py): with the OpenPCDet-exact keys and their
weights our PFE gives their features; our scatter gives their map."""
import copy

import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.map_to_bev import PointPillarScatter
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from plugin_packages import code_blocks
from reference_pcdet import REPO_ROOT as REPO
from reference_pcdet import OPENPCDET_MODE, random_pillars, randomize_norms
from reference_pcdet import openpcdet, openpcdet_config  # noqa: F401  (openpcdet: fixture)

DOC = REPO / 'docs' / 'plugins.md'


def pointpillar_geometry(openpcdet_pkg):
    """Range, voxel size and grid of the real pointpillar.yaml."""
    cfg = openpcdet_config(openpcdet_pkg)
    pc_range = np.array(cfg.DATA_CONFIG.POINT_CLOUD_RANGE, dtype=np.float32)
    voxel = np.array(cfg.DATA_CONFIG.DATA_PROCESSOR[-1].VOXEL_SIZE, dtype=np.float32)
    grid = np.round((pc_range[3:] - pc_range[:3]) / voxel).astype(np.int64)
    return cfg, pc_range, voxel, grid


def vfe_pair(openpcdet_pkg, num_filters, our_keys):
    """Their PillarVFE (pointpillar.yaml's VFE section, NUM_FILTERS replaced) and ours with its
    weights loaded strictly."""
    from pcdet.models.backbones_3d.vfe import PillarVFE as TheirPillarVFE

    cfg, pc_range, voxel, grid = pointpillar_geometry(openpcdet_pkg)
    vfe_cfg = copy.deepcopy(cfg.MODEL.VFE)
    vfe_cfg.NUM_FILTERS = list(num_filters)
    kwargs = dict(num_point_features=4, voxel_size=voxel, point_cloud_range=pc_range, grid_size=grid)
    torch.manual_seed(0)
    theirs = TheirPillarVFE(model_cfg=vfe_cfg, **kwargs)
    randomize_norms(theirs)
    ours = PillarVFE(model_cfg=EasyDict({**vfe_cfg, **our_keys}), **kwargs)
    ours.load_state_dict(theirs.state_dict(), strict=True)
    return theirs, ours, random_pillars(pc_range, voxel, grid)


@pytest.mark.parametrize('num_filters', [[64], [32, 64]])
def test_openpcdet_mode_matches_their_pillar_vfe(openpcdet, num_filters):
    theirs, ours, batch = vfe_pair(openpcdet, num_filters, OPENPCDET_MODE)
    assert (batch['voxel_num_points'] < 32).sum() > 300  # most pillars have padded slots
    for training in (True, False):
        theirs.train(training)
        ours.train(training)
        expect = theirs(dict(batch))['pillar_features']
        got = ours(dict(batch))['pillar_features']
        assert got.shape == expect.shape == (400, num_filters[-1])
        torch.testing.assert_close(got, expect, rtol=0, atol=1e-5)
    for key, value in theirs.state_dict().items():  # the same BatchNorm running statistics after a step
        torch.testing.assert_close(ours.state_dict()[key], value, rtol=0, atol=1e-6, msg=key)


def test_default_mode_differs_from_openpcdet(openpcdet):
    """Our default (LeakyReLU, padded slots masked) computes other features from the same weights,
    and each of the two keys alone is not enough."""
    for keys in ({}, {'ACTIVATION': 'ReLU'}, {'MASK_PADDED_SLOTS': False}):
        theirs, ours, batch = vfe_pair(openpcdet, [64], keys)
        theirs.eval()
        ours.eval()
        with torch.no_grad():
            diff = (ours(dict(batch))['pillar_features'] - theirs(dict(batch))['pillar_features']).abs().max()
        assert diff > 1e-2, keys


def test_pyramid_vfe_accepts_the_openpcdet_mode(openpcdet):
    _, pc_range, voxel, grid = pointpillar_geometry(openpcdet)
    batch = random_pillars(pc_range, voxel, grid)
    cfg = EasyDict({'NAME': 'PyramidPillarVFE', 'NUM_FILTERS': [64], 'USE_NORM': True, 'WITH_DISTANCE': False,
                    'USE_ABSLOTE_XYZ': True, 'BITS': 3, **OPENPCDET_MODE})
    vfe = PyramidPillarVFE(cfg, 4, voxel, pc_range, grid).eval()
    assert isinstance(vfe.pfn_layers[0].act, torch.nn.ReLU) and not vfe.pfn_layers[0].mask_padded_slots
    features, mask = vfe.point_features(batch)
    layer = vfe.pfn_layers[0]
    with torch.no_grad():
        expect = torch.relu(layer.norm(layer.linear(features).permute(0, 2, 1)).permute(0, 2, 1)).max(dim=1)[0]
        torch.testing.assert_close(vfe(dict(batch))['pillar_features'], expect)


def test_bad_pfe_mode_keys_are_named():
    cfg = dict(NAME='PillarVFE', NUM_FILTERS=[64])
    with pytest.raises(ValueError, match=r"ACTIVATION 'GELU' is not one of LeakyReLU, ReLU"):
        PillarVFE(EasyDict(cfg, ACTIVATION='GELU'), 4, [0.2, 0.2, 4], [0, -8, -3, 8, 8, 1])
    with pytest.raises(ValueError, match=r"MASK_PADDED_SLOTS must be True or False, got 'no'"):
        PillarVFE(EasyDict(cfg, MASK_PADDED_SLOTS='no'), 4, [0.2, 0.2, 4], [0, -8, -3, 8, 8, 1])


def test_scatter_matches_their_pointpillar_scatter(openpcdet):
    from pcdet.models.backbones_2d.map_to_bev import PointPillarScatter as TheirScatter

    cfg, pc_range, voxel, grid = pointpillar_geometry(openpcdet)
    batch = random_pillars(pc_range, voxel, grid, batch_size=3)
    batch['pillar_features'] = torch.randn(batch['voxels'].shape[0], 64)
    theirs = TheirScatter(model_cfg=cfg.MODEL.MAP_TO_BEV, grid_size=grid)
    ours = PointPillarScatter(model_cfg=cfg.MODEL.MAP_TO_BEV, grid_size=grid)
    expect = theirs(dict(batch))['spatial_features']
    assert expect.shape == (3, 64, grid[1], grid[0])
    assert torch.equal(ours(dict(batch))['spatial_features'], expect)


def small_tracker_cfg(vfe_name, scatter_name, **vfe_keys):
    from pcdet_sot.config import cfg_from_yaml_file

    cfg = cfg_from_yaml_file(REPO / 'cfgs' / 'synthetic_models' / 'pillartrack_small_car.yaml')
    cfg.MODEL.VFE = EasyDict({'NAME': vfe_name, 'WITH_DISTANCE': False, 'USE_ABSLOTE_XYZ': True, 'USE_NORM': True,
                              'NUM_FILTERS': [32], **vfe_keys})
    cfg.MODEL.MAP_TO_BEV.NAME = scatter_name
    return cfg


def test_their_pillar_vfe_and_scatter_run_in_our_tracker(openpcdet):
    """register_from_openpcdet with the real classes; the tracker with them and the tracker with
    our modules in OpenPCDet mode hold the same tensors and predict the same boxes."""
    from pcdet.models.backbones_2d.map_to_bev import PointPillarScatter as TheirScatter
    from pcdet.models.backbones_3d.vfe import PillarVFE as TheirPillarVFE

    from pcdet_sot.datasets.processor import data_info_from_config
    from pcdet_sot.models import build_network
    from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch

    namespace = {}
    exec(compile(code_blocks(DOC)['file:sot_pcdet_bridge.py'], 'docs/plugins.md#sot_pcdet_bridge', 'exec'), namespace)
    namespace['register']()  # the bridge's entry point: register_from_openpcdet with the real classes
    cfg = small_tracker_cfg('OpenPCDetPillarVFE', 'OpenPCDetPointPillarScatter')
    data_info = data_info_from_config(cfg.DATA_CONFIG)
    torch.manual_seed(0)
    with_theirs = build_network(cfg.MODEL, data_info).eval()
    assert type(with_theirs.vfe) is TheirPillarVFE and type(with_theirs.map_to_bev) is TheirScatter
    randomize_norms(with_theirs.vfe)
    ours_cfg = small_tracker_cfg('PillarVFE', 'PointPillarScatter', **OPENPCDET_MODE)
    with_ours = build_network(ours_cfg.MODEL, data_info).eval()
    with_ours.load_state_dict(with_theirs.state_dict(), strict=True)

    batch = random_pair_batch(data_info, batch_size=2, num_pillars=40, max_points=8, seed=3)
    with torch.no_grad():
        theirs_out = with_theirs(copy.deepcopy(batch))
        ours_out = with_ours(copy.deepcopy(batch))
    assert theirs_out['pred_boxes'].shape == (2, 7) and torch.isfinite(theirs_out['pred_boxes']).all()
    for branch in ('template', 'search'):
        torch.testing.assert_close(ours_out[branch]['pillar_features'], theirs_out[branch]['pillar_features'],
                                   rtol=0, atol=1e-5)
    torch.testing.assert_close(ours_out['pred_boxes'], theirs_out['pred_boxes'], rtol=0, atol=1e-4)


def test_docs_example_openpcdet_exact_pfe_runs(openpcdet, capsys):
    exec(compile(code_blocks(DOC)['run:openpcdet-exact-pfe'], 'docs/plugins.md#openpcdet-exact-pfe', 'exec'), {})
    printed = capsys.readouterr().out
    assert printed.startswith('max difference ') and float(printed.split()[-1]) < 1e-5
