"""Outside modules in our configs: a distribution installed into a temporary site folder
registers classes through the ``pcdet_sot.plugins`` entry point (an OpenPCDet-convention
class via register_from_openpcdet, or a native one via register), and a tracker config names
them."""
import sys
from importlib import metadata
from pathlib import Path

import pytest
import torch
from easydict import EasyDict

from pcdet_sot import registry
from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file
from pcdet_sot.datasets.processor import data_info_from_config
from pcdet_sot.integrations.openpcdet import TRACKER_BUILD_KWARGS, register_from_openpcdet
from pcdet_sot.models import build_network
from pcdet_sot.models.map_to_bev import PointPillarScatter
from pcdet_sot.models.model_utils.dummy_inputs import random_pair_batch
from pcdet_sot.models.vfe import PillarVFE
from plugin_packages import code_blocks, openpcdet_files, sandbox  # noqa: F401  (sandbox: fixture)

REPO = Path(__file__).resolve().parent.parent
SMALL_CFG = REPO / 'cfgs' / 'synthetic_models' / 'pillartrack_small_car.yaml'

BRIDGE = {'sot_pcdet_bridge.py': """
    from pcdet.models.backbones_2d.map_to_bev import PointPillarScatter
    from pcdet.models.backbones_3d.vfe import PillarVFE

    from pcdet_sot.integrations.openpcdet import register_from_openpcdet


    def register():
        register_from_openpcdet('VFE', PillarVFE, name='OpenPCDetPillarVFE')
        register_from_openpcdet('MAP_TO_BEV', PointPillarScatter, name='OpenPCDetPointPillarScatter')
"""}


def small_tracker_cfg(*overrides):
    cfg = cfg_from_yaml_file(SMALL_CFG)
    cfg_from_list(list(overrides), cfg)
    return cfg, data_info_from_config(cfg.DATA_CONFIG)


def test_openpcdet_classes_from_an_installed_plugin_run_in_a_tracker(sandbox):
    sandbox.write(openpcdet_files(own_modules=True))
    sandbox.install('sot-pcdet-bridge', '0.1', {'pcdet_sot.plugins': {'bridge': 'sot_pcdet_bridge:register'}}, BRIDGE)
    assert 'bridge' in [ep.name for ep in metadata.entry_points(group='pcdet_sot.plugins')]
    assert 'OpenPCDetPillarVFE' not in registry.get_family('VFE') and 'pcdet' not in sys.modules

    cfg, info = small_tracker_cfg('MODEL.VFE.NAME', 'OpenPCDetPillarVFE',
                                  'MODEL.MAP_TO_BEV.NAME', 'OpenPCDetPointPillarScatter')
    torch.manual_seed(0)
    model = build_network(cfg.MODEL, info)  # the first lookup miss loads the entry points
    assert type(model.vfe).__module__ == 'pcdet.models.backbones_3d.vfe.pillar_vfe'
    assert type(model.map_to_bev).__module__ == 'pcdet.models.backbones_2d.map_to_bev.pointpillar_scatter'
    assert registry.get_module('VFE', 'PillarVFE') is PillarVFE  # ours untouched

    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.01)
    for _ in range(2):  # the head's output layers start at zero: the first step moves only them
        optimizer.zero_grad()
        loss, tb_dict, _ = model(random_pair_batch(info, batch_size=2, num_pillars=48, seed=1))
        loss.backward()
        optimizer.step()
    assert torch.isfinite(loss) and tb_dict['loss'] > 0
    assert model.vfe.linear.weight.grad.abs().sum() > 0  # their VFE is wired into our loss

    model.eval()
    with torch.no_grad():
        out = model(random_pair_batch(info, batch_size=2, num_pillars=48, seed=2))
    nx, ny, _ = (int(v) for v in info['grid_size'])
    assert out['search']['spatial_features'].shape == (2, 32, ny, nx)
    assert out['pred_boxes'].shape == (2, 7) and torch.isfinite(out['pred_boxes']).all()
    assert out['has_foreground'].shape == (2,)


def test_tracker_passes_the_keywords_register_from_openpcdet_checks(sandbox):
    seen = {}

    class RecordingVFE(PillarVFE):
        def __init__(self, **kwargs):
            seen['VFE'] = sorted(kwargs)
            super().__init__(**kwargs)

    class RecordingScatter(PointPillarScatter):
        def __init__(self, **kwargs):
            seen['MAP_TO_BEV'] = sorted(kwargs)
            super().__init__(**kwargs)

    registry.register('VFE', obj=RecordingVFE)
    registry.register('MAP_TO_BEV', obj=RecordingScatter)
    cfg, info = small_tracker_cfg('MODEL.VFE.NAME', 'RecordingVFE', 'MODEL.MAP_TO_BEV.NAME', 'RecordingScatter')
    build_network(cfg.MODEL, info)
    assert seen == {family: sorted(kwargs) for family, kwargs in TRACKER_BUILD_KWARGS.items()}


def test_register_from_openpcdet_refuses_what_the_tracker_cannot_build(sandbox):
    class NeedsDepth(PillarVFE):
        def __init__(self, model_cfg, num_point_features, voxel_size, point_cloud_range, depth_bins, **kwargs):
            super().__init__(model_cfg, num_point_features, voxel_size, point_cloud_range)

    class NoKwargs(torch.nn.Module):
        def __init__(self, model_cfg, grid_size_xy):
            super().__init__()

    class NoOutputDim(torch.nn.Module):
        def __init__(self, model_cfg, **kwargs):
            super().__init__()

    with pytest.raises(TypeError, match=r"NeedsDepth cannot be built as our VFE: its constructor requires "
                                        r"\['depth_bins'\], which the tracker does not pass"):
        register_from_openpcdet('VFE', NeedsDepth)
    with pytest.raises(TypeError, match=r"does not accept \['grid_size'\] \(and has no \*\*kwargs\) and "
                                        r"requires \['grid_size_xy'\]"):
        register_from_openpcdet('MAP_TO_BEV', NoKwargs)
    with pytest.raises(TypeError, match=r'NoOutputDim has no get_output_feature_dim\(\)'):
        register_from_openpcdet('VFE', NoOutputDim)
    with pytest.raises(registry.RegistryError, match=r"supports VFE, MAP_TO_BEV, not 'BACKBONE_2D'.*"
                                                     r"multi_scale_features"):
        register_from_openpcdet('BACKBONE_2D', PillarVFE)
    with pytest.raises(TypeError, match='needs a class'):
        register_from_openpcdet('VFE', PillarVFE(EasyDict({'NUM_FILTERS': [8]}), 4, [0.1, 0.1, 4], [0, 0, 0, 1, 1, 4]))

    their_like = type('PillarVFE', (PillarVFE,), {})  # same name as ours
    with pytest.raises(registry.RegistryError, match="VFE already has a module named 'PillarVFE'"):
        register_from_openpcdet('VFE', their_like)
    assert register_from_openpcdet('VFE', their_like, name='TheirPillarVFE') is their_like
    assert registry.get_module('VFE', 'TheirPillarVFE') is their_like


def test_docs_example_plugin_package_is_found_and_built(sandbox, monkeypatch, capsys):
    tomllib = pytest.importorskip('tomllib')
    blocks = code_blocks(REPO / 'docs' / 'plugins.md')
    project = tomllib.loads(blocks['file:pyproject.toml'])['project']
    sources = {tag.split(':', 1)[1]: code for tag, code in blocks.items()
               if tag.startswith('file:') and tag != 'file:pyproject.toml'}
    assert 'my_sot_plugins/__init__.py' in sources and 'my_pillartrack.yaml' in sources
    sandbox.install(project['name'], project['version'], project['entry-points'], sources)
    monkeypatch.chdir(sandbox.site)

    exec(compile(blocks['run:use-plugin'], 'docs/plugins.md#use-plugin', 'exec'), {})
    printed = capsys.readouterr().out.split('\n')
    assert printed[0] == 'MeanPillarVFE' and printed[1] == 'torch.Size([2, 7])'
    assert registry.get_module('VFE', 'MeanPillarVFE').__module__ == 'my_sot_plugins'
