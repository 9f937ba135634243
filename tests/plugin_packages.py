"""Outside packages written into a temporary folder for the plugin tests: a plugin distribution
(a ``*.dist-info`` with ``entry_points.txt`` next to the code, as ``pip install --target``
leaves it) and a minimal OpenPCDet-shaped ``pcdet`` package.

``sandbox`` (a fixture; import it into a test module) gives a site folder on ``sys.path`` and
undoes everything at teardown: the modules imported from the folder, the registry tables and
the plugins-loaded flag.
"""
import contextlib
import importlib
import re
import sys
import textwrap
from pathlib import Path

import pytest

from pcdet_sot import registry


def write_tree(root, files):
    """Write ``{relative path: source}`` under ``root`` (sources are dedented)."""
    root = Path(root)
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text).lstrip('\n'))


def write_distribution(site, name, version, entry_points, files=None):
    """An installed distribution in ``site``: its ``files`` and ``<name>-<version>.dist-info``
    with ``METADATA`` and ``entry_points.txt`` (``{group: {entry name: target}}``)."""
    write_tree(site, files or {})
    dist = Path(site) / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir(parents=True)
    (dist / 'METADATA').write_text(f'Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n')
    lines = []
    for group, entries in entry_points.items():
        lines.append(f'[{group}]')
        lines += [f'{key} = {target}' for key, target in entries.items()]
    (dist / 'entry_points.txt').write_text('\n'.join(lines) + '\n')
    return dist


class Sandbox:
    def __init__(self, site):
        self.site = site
        self.top_level = set()

    def install(self, name, version, entry_points, files=None):
        self.top_level.update(Path(rel).parts[0].removesuffix('.py') for rel in files or {})
        dist = write_distribution(self.site, name, version, entry_points, files)
        importlib.invalidate_caches()
        return dist

    def write(self, files):
        self.top_level.update(Path(rel).parts[0].removesuffix('.py') for rel in files)
        write_tree(self.site, files)
        importlib.invalidate_caches()

    def purge_modules(self):
        for mod in [m for m in sys.modules if m.split('.')[0] in self.top_level]:
            del sys.modules[mod]


@contextlib.contextmanager
def registry_restored():
    """Undo changes to our registry tables (e.g. register_from_openpcdet) on exit."""
    tables = {family: registry.get_family(family) for family in registry.FAMILY_PACKAGES}
    saved = {family: dict(table) for family, table in tables.items()}
    try:
        yield
    finally:
        for family, table in tables.items():
            table.clear()
            table.update(saved[family])


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    site = tmp_path / 'site'
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(registry, '_plugins_loaded', False)
    box = Sandbox(site)
    with registry_restored():
        yield box
        box.purge_modules()


def code_blocks(markdown_path):
    """``{first-line tag: code}`` of the fenced blocks of a markdown file whose first line is a
    ``# file: <path>`` or ``# run: <label>`` comment."""
    text = Path(markdown_path).read_text()
    blocks = {}
    for body in re.findall(r'```[a-z]*\n(.*?)```', text, flags=re.S):
        first, _, rest = body.partition('\n')
        match = re.match(r'#\s*(file|run):\s*(\S+)', first)
        if match:
            blocks[f'{match.group(1)}:{match.group(2)}'] = rest
    return blocks


# ----------------------------------------------------------------------------- OpenPCDet-like
_VFE_TEMPLATE = """
    import torch.nn as nn


    class VFETemplate(nn.Module):
        def __init__(self, model_cfg, **kwargs):
            super().__init__()
            self.model_cfg = model_cfg

        def get_output_feature_dim(self):
            raise NotImplementedError

        def forward(self, **kwargs):
            raise NotImplementedError
"""

# OpenPCDet's own convention, written small: (model_cfg, num_point_features, voxel_size,
# point_cloud_range, **kwargs); voxel_coords may arrive as floats (its load_data_to_gpu).
_THEIR_PILLAR_VFE = """
    import torch
    import torch.nn as nn

    from .vfe_template import VFETemplate


    class PillarVFE(VFETemplate):
        def __init__(self, model_cfg, num_point_features, voxel_size, point_cloud_range, **kwargs):
            super().__init__(model_cfg=model_cfg)
            self.out_dim = model_cfg.NUM_FILTERS[-1]
            self.linear = nn.Linear(num_point_features + 3, self.out_dim)
            self.voxel_size = torch.tensor(list(voxel_size), dtype=torch.float32)
            self.range_min = torch.tensor(list(point_cloud_range)[:3], dtype=torch.float32)

        def get_output_feature_dim(self):
            return self.out_dim

        def forward(self, batch_dict, **kwargs):
            voxels, num, coords = batch_dict['voxels'], batch_dict['voxel_num_points'], batch_dict['voxel_coords']
            centre = coords[:, [3, 2, 1]].float() * self.voxel_size + self.voxel_size / 2 + self.range_min
            x = torch.cat([voxels, voxels[..., :3] - centre[:, None]], dim=-1)
            mask = (torch.arange(voxels.shape[1])[None] < num[:, None]).unsqueeze(-1)
            x = torch.relu(self.linear(x)) * mask
            batch_dict['pillar_features'] = x.max(dim=1)[0]
            return batch_dict
"""

_THEIR_SCATTER = """
    import torch
    import torch.nn as nn


    class PointPillarScatter(nn.Module):
        def __init__(self, model_cfg, grid_size, **kwargs):
            super().__init__()
            self.model_cfg = model_cfg
            self.num_bev_features = model_cfg.NUM_BEV_FEATURES
            self.nx, self.ny, self.nz = grid_size

        def forward(self, batch_dict, **kwargs):
            feats, coords = batch_dict['pillar_features'], batch_dict['voxel_coords'].long()
            batch_size = int(coords[:, 0].max()) + 1
            out = feats.new_zeros(batch_size, self.ny * self.nx, feats.shape[1])
            out[coords[:, 0], coords[:, 2] * self.nx + coords[:, 3]] = feats
            batch_dict['spatial_features'] = out.view(batch_size, self.ny, self.nx, -1).permute(0, 3, 1, 2)
            return batch_dict
"""

_HEIGHT_COMPRESSION = """
    import torch.nn as nn


    class HeightCompression(nn.Module):
        def __init__(self, model_cfg, **kwargs):
            super().__init__()
            self.num_bev_features = model_cfg.NUM_BEV_FEATURES
"""

_BASE_BEV_BACKBONE = """
    import torch.nn as nn


    class BaseBEVBackbone(nn.Module):
        def __init__(self, model_cfg, input_channels):
            super().__init__()
            self.num_bev_features = input_channels
"""

# The builder of OpenPCDet's Detector3DTemplate, cut down to the three 2D/pillar stages:
# the same __all__ lookups, constructor keywords and model_info_dict bookkeeping.
_DETECTOR_TEMPLATE = """
    import torch.nn as nn

    from .. import backbones_2d
    from ..backbones_2d import map_to_bev
    from ..backbones_3d import vfe


    class Detector3DTemplate(nn.Module):
        module_topology = ['vfe', 'map_to_bev', 'backbone_2d']

        def __init__(self, model_cfg, dataset):
            super().__init__()
            self.model_cfg = model_cfg
            self.dataset = dataset
            self.module_list = self.build_networks()

        def build_networks(self):
            model_info_dict = {
                'module_list': [],
                'num_rawpoint_features': self.dataset.point_feature_encoder.num_point_features,
                'num_point_features': self.dataset.point_feature_encoder.num_point_features,
                'grid_size': self.dataset.grid_size,
                'point_cloud_range': self.dataset.point_cloud_range,
                'voxel_size': self.dataset.voxel_size,
                'depth_downsample_factor': self.dataset.depth_downsample_factor,
            }
            for module_name in self.module_topology:
                module, model_info_dict = getattr(self, 'build_%s' % module_name)(model_info_dict=model_info_dict)
                self.add_module(module_name, module)
            return model_info_dict['module_list']

        def build_vfe(self, model_info_dict):
            if self.model_cfg.get('VFE', None) is None:
                return None, model_info_dict
            vfe_module = vfe.__all__[self.model_cfg.VFE.NAME](
                model_cfg=self.model_cfg.VFE,
                num_point_features=model_info_dict['num_rawpoint_features'],
                point_cloud_range=model_info_dict['point_cloud_range'],
                voxel_size=model_info_dict['voxel_size'],
                grid_size=model_info_dict['grid_size'],
                depth_downsample_factor=model_info_dict['depth_downsample_factor'],
            )
            model_info_dict['num_point_features'] = vfe_module.get_output_feature_dim()
            model_info_dict['module_list'].append(vfe_module)
            return vfe_module, model_info_dict

        def build_map_to_bev(self, model_info_dict):
            if self.model_cfg.get('MAP_TO_BEV', None) is None:
                return None, model_info_dict
            map_to_bev_module = map_to_bev.__all__[self.model_cfg.MAP_TO_BEV.NAME](
                model_cfg=self.model_cfg.MAP_TO_BEV,
                grid_size=model_info_dict['grid_size'],
            )
            model_info_dict['module_list'].append(map_to_bev_module)
            model_info_dict['num_bev_features'] = map_to_bev_module.num_bev_features
            return map_to_bev_module, model_info_dict

        def build_backbone_2d(self, model_info_dict):
            if self.model_cfg.get('BACKBONE_2D', None) is None:
                return None, model_info_dict
            backbone_2d_module = backbones_2d.__all__[self.model_cfg.BACKBONE_2D.NAME](
                model_cfg=self.model_cfg.BACKBONE_2D,
                input_channels=model_info_dict.get('num_bev_features', None),
            )
            model_info_dict['module_list'].append(backbone_2d_module)
            model_info_dict['num_bev_features'] = backbone_2d_module.num_bev_features
            return backbone_2d_module, model_info_dict

        def forward(self, batch_dict):
            for module in self.module_list:
                batch_dict = module(batch_dict)
            return batch_dict
"""

# OpenPCDet's load_data_to_gpu turns every array (voxel_coords and voxel_num_points included)
# into a float tensor; kept on the CPU here.
_MODELS_INIT = """
    import numpy as np
    import torch


    def load_data_to_gpu(batch_dict):
        for key, val in batch_dict.items():
            if isinstance(val, np.ndarray):
                batch_dict[key] = torch.from_numpy(val).float()
"""


def openpcdet_files(own_modules=False):
    """Sources of a ``pcdet`` package with OpenPCDet's registry layout. ``own_modules`` adds
    its own ``PillarVFE`` and ``PointPillarScatter`` (names real OpenPCDet has too)."""
    vfe_imports = 'from .vfe_template import VFETemplate\n'
    vfe_all = "__all__ = {'VFETemplate': VFETemplate}\n"
    bev_imports = 'from .height_compression import HeightCompression\n'
    bev_all = "__all__ = {'HeightCompression': HeightCompression}\n"
    files = {
        'pcdet/__init__.py': "__version__ = '0.6.0+fake'\n",
        'pcdet/models/__init__.py': _MODELS_INIT,
        'pcdet/models/backbones_3d/__init__.py': '__all__ = {}\n',
        'pcdet/models/backbones_3d/vfe/vfe_template.py': _VFE_TEMPLATE,
        'pcdet/models/backbones_2d/__init__.py':
            "from .base_bev_backbone import BaseBEVBackbone\n\n__all__ = {'BaseBEVBackbone': BaseBEVBackbone}\n",
        'pcdet/models/backbones_2d/base_bev_backbone.py': _BASE_BEV_BACKBONE,
        'pcdet/models/backbones_2d/map_to_bev/height_compression.py': _HEIGHT_COMPRESSION,
        'pcdet/models/detectors/__init__.py': 'from .detector3d_template import Detector3DTemplate\n',
        'pcdet/models/detectors/detector3d_template.py': _DETECTOR_TEMPLATE,
    }
    if own_modules:
        files['pcdet/models/backbones_3d/vfe/pillar_vfe.py'] = _THEIR_PILLAR_VFE
        files['pcdet/models/backbones_2d/map_to_bev/pointpillar_scatter.py'] = _THEIR_SCATTER
        vfe_imports += 'from .pillar_vfe import PillarVFE\n'
        vfe_all = "__all__ = {'VFETemplate': VFETemplate, 'PillarVFE': PillarVFE}\n"
        bev_imports += 'from .pointpillar_scatter import PointPillarScatter\n'
        bev_all = "__all__ = {'HeightCompression': HeightCompression, 'PointPillarScatter': PointPillarScatter}\n"
    files['pcdet/models/backbones_3d/vfe/__init__.py'] = vfe_imports + '\n' + vfe_all
    files['pcdet/models/backbones_2d/map_to_bev/__init__.py'] = bev_imports + '\n' + bev_all
    return files
