"""Modules registered from outside the library get the fast-path graphs (issue 31, item 2): a
plug-in VFE and a plug-in backbone, defined and registered here, are traced through the model's
walk and agree with eager; a module that cannot be traced is logged once and runs eager."""
import logging

import numpy as np
import pytest
import torch
import torch.nn as nn
from easydict import EasyDict

from pcdet_sot import registry
from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.processor.pillarize import data_info_from_config
from pcdet_sot.inference.parity import jittered_samples, randomize_untrained_layers
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.models import build_network
from pcdet_sot.tracking.builder import build_processor

from stand_in_net import car_box, car_scan

CFG = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
CENTRE = np.array([12.0, 3.0, -0.8])


class MaxPoolVFE(nn.Module):
    """A plug-in VFE: a per-point MLP on the raw point columns, max over each pillar's points.

    batch_dict in: ``voxels`` (M, P, C), ``voxel_num_points`` (M,), ``voxel_coords`` (M, 4).
    Out: ``pillar_features`` (M, NUM_FILTERS[-1]).
    """

    def __init__(self, model_cfg, num_point_features, **kwargs):
        super().__init__()
        self.out = int(model_cfg.NUM_FILTERS[-1])
        self.mlp = nn.Sequential(nn.Linear(num_point_features, self.out), nn.ReLU(), nn.Linear(self.out, self.out))

    def get_output_feature_dim(self):
        return self.out

    def forward(self, batch_dict):
        voxels = batch_dict['voxels']
        mask = torch.arange(voxels.shape[1])[None] < batch_dict['voxel_num_points'][:, None]
        x = self.mlp(voxels).masked_fill(~mask[..., None], float('-inf')).max(dim=1)[0]
        batch_dict['pillar_features'] = torch.where(torch.isfinite(x), x, torch.zeros_like(x))
        return batch_dict


class PoolAcrossPillarsVFE(MaxPoolVFE):
    """A VFE whose features depend on every pillar of the call (centred on their mean): its
    graph on padded pillars disagrees with it, so it runs eager."""

    def forward(self, batch_dict):
        batch_dict = super().forward(batch_dict)
        batch_dict['pillar_features'] = batch_dict['pillar_features'] - batch_dict['pillar_features'].mean(0)
        return batch_dict


class ConvPyramid(nn.Module):
    """A plug-in backbone: strided convs with the strides and widths of ``LIKE`` (the built-in's).

    batch_dict in: ``spatial_features`` (B, C, ny, nx). Out: ``multi_scale_features``, a list of
    (B, C_l, H_l, W_l).
    """

    LIKE = {'strides': [4, 8, 16, 32], 'channels': [32, 64, 128, 256]}

    def __init__(self, model_cfg, input_channels, **kwargs):
        super().__init__()
        self.feature_strides, self.num_channels_per_level = self.LIKE['strides'], self.LIKE['channels']
        widths = [input_channels] + self.num_channels_per_level
        steps = [self.feature_strides[0]] + [b // a for a, b in zip(self.feature_strides, self.feature_strides[1:])]
        self.convs = nn.ModuleList([nn.Conv2d(widths[i], widths[i + 1], steps[i] + 1, steps[i], steps[i] // 2)
                                    for i in range(len(steps))])

    def forward(self, batch_dict):
        x, outs = batch_dict['spatial_features'], []
        for conv in self.convs:
            x = torch.relu(conv(x))
            outs.append(x)
        batch_dict['multi_scale_features'] = outs
        return batch_dict


class CoordsReadingBackbone(ConvPyramid):
    """A backbone that reads a key outside its contract (``voxel_coords``): its graph, fed
    ``spatial_features`` only, cannot be traced."""

    def forward(self, batch_dict):
        batch_dict['spatial_features'] = batch_dict['spatial_features'] + 0 * batch_dict['voxel_coords'].sum()
        return super().forward(batch_dict)


PLUGINS = {'VFE': [MaxPoolVFE, PoolAcrossPillarsVFE], 'BACKBONE_2D': [ConvPyramid, CoordsReadingBackbone]}


@pytest.fixture(scope='module')
def registered():
    """The plug-ins in the live registries (as another repo's register calls put them), removed after."""
    tables = {family: registry.get_family(family) for family in PLUGINS}
    before = {family: dict(table) for family, table in tables.items()}
    for family, classes in PLUGINS.items():
        for cls in classes:
            registry.register(family, obj=cls, config_keys={'NUM_FILTERS': [int]})
    yield
    for family, table in tables.items():
        table.clear()
        table.update(before[family])


def plugin_network(vfe='MaxPoolVFE', backbone='ConvPyramid'):
    cfg = cfg_from_yaml_file(CFG)
    cfg.MODEL.VFE = EasyDict(NAME=vfe, NUM_FILTERS=[cfg.MODEL.MAP_TO_BEV.NUM_BEV_FEATURES])
    cfg.MODEL.BACKBONE_2D = EasyDict(NAME=backbone)
    torch.manual_seed(0)
    model = build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG))
    randomize_untrained_layers(model, seed=2).eval()
    samples = jittered_samples(build_processor(cfg.DATA_CONFIG), car_scan(CENTRE), car_box(CENTRE), 3)
    return model, samples


def assert_agree(fast, plain):
    np.testing.assert_allclose(fast[0], plain[0], atol=1e-5)
    np.testing.assert_allclose(fast[2], plain[2], atol=1e-6)
    np.testing.assert_array_equal(fast[1], plain[1])


@pytest.mark.parametrize('engine', ['torchscript', 'onnxruntime'])
def test_plugin_vfe_and_backbone_get_graphs_that_agree_with_eager(registered, engine, caplog):
    if engine == 'onnxruntime':
        pytest.importorskip('onnxruntime')
    model, samples = plugin_network()
    runner = TorchRunner(model, FastPathOptions(dense_engine=engine, batch_threads=1))
    eager = TorchRunner(model, FastPathOptions(dense_engine='eager', batch_threads=1))
    assert not runner.use_sparse_vfe   # not the PillarVFE family: the VFE's own graph, not the valid-points PFN
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.inference.graphs'):
        for batch in ([samples[0]], samples):
            assert_agree(runner.predict(batch), eager.predict(batch))
    assert runner.graphs.eager == {} and not caplog.records
    assert {key[0] for key in runner.graphs.graphs} == {'vfe', 'backbone', 'neck_head'}
    assert runner.graphs.backbone_applies and runner.graphs.pair_applies


def test_untraceable_plugins_are_logged_once_by_name_and_run_eager(registered, caplog):
    model, samples = plugin_network('PoolAcrossPillarsVFE', 'CoordsReadingBackbone')
    runner = TorchRunner(model, FastPathOptions(batch_threads=1))
    eager = TorchRunner(model, FastPathOptions(dense_engine='eager', batch_threads=1))
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.inference.graphs'):
        for _ in range(2):
            assert_agree(runner.predict(samples), eager.predict(samples))
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2, messages
    assert any(m.startswith('PoolAcrossPillarsVFE (vfe) is not traced and runs eager') and 'pillar count' in m
               for m in messages)
    assert any(m.startswith('CoordsReadingBackbone (backbone) is not traced and runs eager') and "'voxel_coords'" in m
               for m in messages)
    again = TorchRunner(model, FastPathOptions(batch_threads=1))   # once per process, not per runner
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.inference.graphs'):
        assert_agree(again.predict(samples), eager.predict(samples))
    assert len(caplog.records) == 2 and set(again.graphs.eager) == {'vfe', 'backbone'}
    assert set(runner.graphs.eager) == {'vfe', 'backbone'}
    assert {key[0] for key in runner.graphs.graphs} == {'neck_head'}   # the built-in neck and head still are
