"""Our modules inside an OpenPCDet-shaped package: register_into, then that package's own
builder (Detector3DTemplate-style __all__ lookups) builds and runs them on real KITTI pillars."""
import importlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.kitti.reader import read_calib, read_tracking_labels, read_velodyne
from pcdet_sot.datasets.processor import Pillarizer, crop_search, crop_template
from pcdet_sot.datasets.sot_dataset import load_data_to_device
from pcdet_sot.integrations.openpcdet import register_into
from pcdet_sot.models.backbones_2d import PVTv2Siamese
from pcdet_sot.models.map_to_bev import PointPillarScatter
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.registry import RegistryError
from plugin_packages import openpcdet_files, sandbox  # noqa: F401  (sandbox: fixture)

REPO = Path(__file__).resolve().parent.parent
CAR_CFG = REPO / 'cfgs' / 'dataset_configs' / 'kitti_tracking_car.yaml'
VFE_ALL = 'pcdet.models.backbones_3d.vfe.__all__'
BEV_ALL = 'pcdet.models.backbones_2d.map_to_bev.__all__'
BB2D_ALL = 'pcdet.models.backbones_2d.__all__'


def openpcdet_collate(samples):
    """OpenPCDet's collate for voxel keys: concatenate, batch index padded in front of (z, y, x)."""
    return dict(
        voxels=np.concatenate([s['voxels'] for s in samples]),
        voxel_num_points=np.concatenate([s['voxel_num_points'] for s in samples]),
        voxel_coords=np.concatenate([np.pad(s['voxel_coords'], ((0, 0), (1, 0)), constant_values=i)
                                     for i, s in enumerate(samples)]),
        batch_size=len(samples))


@pytest.fixture(scope='module')
def van_pillars(kitti_root):
    """Search area and template (canonical frame) around the Van of sequence 0, frame 0,
    pillarized with the Car config's grid."""
    calib = read_calib(kitti_root / 'calib' / '0000.txt')
    van = next(lab for lab in read_tracking_labels(kitti_root / 'label_02' / '0000.txt', calib)
               if lab.frame == 0 and lab.type == 'Van')
    points = read_velodyne(kitti_root / 'velodyne' / '0000' / '000000.bin')
    data_cfg = cfg_from_yaml_file(CAR_CFG)
    pillarize = Pillarizer.from_config(data_cfg, training=False)
    search = pillarize(crop_search(points, van.box_lidar[:3], data_cfg.POINT_CLOUD_RANGE))
    template = pillarize(crop_template(points, van.box_lidar))
    return data_cfg, pillarize, [search, template]


def fake_dataset(data_cfg, pillarize):
    """What Detector3DTemplate reads from its dataset."""
    return SimpleNamespace(point_feature_encoder=SimpleNamespace(num_point_features=data_cfg.NUM_POINT_FEATURES),
                           grid_size=pillarize.grid_size, point_cloud_range=np.array(data_cfg.POINT_CLOUD_RANGE),
                           voxel_size=np.array(data_cfg.DATA_PROCESSOR.VOXEL_SIZE), depth_downsample_factor=None)


@pytest.mark.parametrize('vfe_name,vfe_cls', [('PyramidPillarVFE', PyramidPillarVFE), ('PillarVFE', PillarVFE)])
def test_openpcdet_builder_runs_our_modules_on_kitti_pillars(sandbox, van_pillars, vfe_name, vfe_cls):
    data_cfg, pillarize, samples = van_pillars
    sandbox.write(openpcdet_files())
    report = register_into('pcdet')
    assert report[VFE_ALL] == {'PillarVFE': 'inserted', 'PyramidPillarVFE': 'inserted'}
    assert report[BEV_ALL] == {'PointPillarScatter': 'inserted'}
    assert report[BB2D_ALL] == {'PVTv2Siamese': 'inserted'}
    pcdet_vfe = importlib.import_module('pcdet.models.backbones_3d.vfe')
    assert pcdet_vfe.__all__['VFETemplate'].__module__.startswith('pcdet.')  # theirs kept

    from pcdet.models import load_data_to_gpu
    from pcdet.models.detectors import Detector3DTemplate
    model_cfg = EasyDict({'VFE': {'NAME': vfe_name, 'WITH_DISTANCE': False, 'USE_ABSLOTE_XYZ': True,
                                  'USE_NORM': True, 'NUM_FILTERS': [32]},
                          'MAP_TO_BEV': {'NAME': 'PointPillarScatter', 'NUM_BEV_FEATURES': 32}})
    torch.manual_seed(0)
    detector = Detector3DTemplate(model_cfg, fake_dataset(data_cfg, pillarize)).eval()
    assert type(detector.vfe) is vfe_cls and type(detector.map_to_bev) is PointPillarScatter
    assert detector.backbone_2d is None

    float_batch = openpcdet_collate(samples)
    load_data_to_gpu(float_batch)  # in place, like OpenPCDet's: coords arrive as floats
    assert float_batch['voxel_coords'].dtype == torch.float32
    with torch.no_grad():
        out = detector(float_batch)
        int_out = detector(load_data_to_device(openpcdet_collate(samples), 'cpu'))

    counts = [s['voxels'].shape[0] for s in samples]
    assert counts[0] > 500 and counts[1] > 100  # the Van crop is far from empty
    feats, bev = out['pillar_features'], out['spatial_features']
    nx, ny, _ = pillarize.grid_size
    assert feats.shape == (sum(counts), 32) and bev.shape == (2, 32, ny, nx)
    assert torch.isfinite(bev).all() and feats.std() > 0
    assert torch.equal(bev, int_out['spatial_features'])
    coords = float_batch['voxel_coords'].long()
    assert torch.equal(bev[coords[:, 0], :, coords[:, 2], coords[:, 3]], feats)
    occupied = (bev != 0).any(dim=1)
    assert occupied.sum(dim=(1, 2)).tolist() == counts  # every pillar, and nothing else, lands on the map

    pvt_cfg = EasyDict({'NAME': 'PVTv2Siamese', 'DEPTHS': [1, 1], 'EMBED_DIMS': [16, 32], 'NUM_HEADS': [1, 2],
                        'MLP_RATIOS': [2, 2], 'SR_RATIOS': [2, 1], 'PATCH_SIZE': [7, 3], 'PATCH_STRIDE': [4, 2]})
    pcdet_bb2d = importlib.import_module('pcdet.models.backbones_2d')
    backbone = pcdet_bb2d.__all__['PVTv2Siamese'](model_cfg=pvt_cfg, input_channels=32).eval()  # their kwargs
    with torch.no_grad():
        maps = backbone(out)['multi_scale_features']
    assert [tuple(m.shape) for m in maps] == [(2, 16, ny // 4, nx // 4), (2, 32, ny // 8, nx // 8)]


def test_package_object_accepted_and_repeat_reports_present(sandbox):
    sandbox.write(openpcdet_files())
    import pcdet
    first = register_into(pcdet)
    second = register_into(pcdet)
    assert set(first[VFE_ALL].values()) == {'inserted'}
    assert {path: set(entries.values()) for path, entries in second.items()} == \
        {VFE_ALL: {'present'}, BEV_ALL: {'present'}, BB2D_ALL: {'present'}}


def test_clash_names_every_taken_name_and_inserts_nothing(sandbox):
    sandbox.write(openpcdet_files(own_modules=True))
    vfe = importlib.import_module('pcdet.models.backbones_3d.vfe')
    bev = importlib.import_module('pcdet.models.backbones_2d.map_to_bev')
    theirs_vfe, theirs_bev = dict(vfe.__all__), dict(bev.__all__)

    with pytest.raises(RegistryError) as err:
        register_into('pcdet')
    msg = str(err.value)
    assert f"{VFE_ALL}['PillarVFE'] is pcdet.models.backbones_3d.vfe.pillar_vfe.PillarVFE" in msg
    assert f"{BEV_ALL}['PointPillarScatter']" in msg and 'override=True' in msg and "prefix=" in msg
    assert vfe.__all__ == theirs_vfe and bev.__all__ == theirs_bev  # not even the non-clashing ones

    report = register_into('pcdet', prefix='Sot')
    assert report[VFE_ALL] == {'SotPillarVFE': 'inserted', 'SotPyramidPillarVFE': 'inserted'}
    assert vfe.__all__['PillarVFE'] is theirs_vfe['PillarVFE'] and vfe.__all__['SotPillarVFE'] is PillarVFE

    report = register_into('pcdet', override=True)
    assert report[VFE_ALL] == {'PillarVFE': 'replaced', 'PyramidPillarVFE': 'inserted'}
    assert report[BEV_ALL] == {'PointPillarScatter': 'replaced'}
    assert vfe.__all__['PillarVFE'] is PillarVFE and bev.__all__['PointPillarScatter'] is PointPillarScatter
    assert vfe.__all__['VFETemplate'] is theirs_vfe['VFETemplate']


def test_names_pick_modules(sandbox):
    sandbox.write(openpcdet_files(own_modules=True))
    report = register_into('pcdet', names=['PyramidPillarVFE', 'PVTv2Siamese'])
    assert report == {VFE_ALL: {'PyramidPillarVFE': 'inserted'}, BEV_ALL: {}, BB2D_ALL: {'PVTv2Siamese': 'inserted'}}
    assert importlib.import_module('pcdet.models.backbones_2d').__all__['PVTv2Siamese'] is PVTv2Siamese
    with pytest.raises(RegistryError, match=r"unknown module name\(s\) \['PyramidVFE'\].*PyramidPillarVFE"):
        register_into('pcdet', names=['PyramidVFE'])


def test_package_without_openpcdet_layout_is_refused(sandbox):
    sandbox.write({'notpcdet/__init__.py': '', 'notpcdet/models/__init__.py': ''})
    with pytest.raises(ImportError, match=r'notpcdet is not laid out like OpenPCDet: cannot import '
                                          r'notpcdet\.models\.backbones_3d\.vfe'):
        register_into('notpcdet')
    sandbox.write({'listpcdet/models/backbones_3d/vfe/__init__.py': "__all__ = ['PillarVFE']\n"})
    with pytest.raises(TypeError, match=r'listpcdet\.models\.backbones_3d\.vfe\.__all__ must be the dict'):
        register_into('listpcdet')
    sandbox.write({'brokenpcdet/__init__.py': '', 'brokenpcdet/models/__init__.py': '',
                   'brokenpcdet/models/backbones_3d/__init__.py': '',
                   'brokenpcdet/models/backbones_3d/vfe/__init__.py': 'import spconv_not_installed\n'})
    with pytest.raises(ModuleNotFoundError, match="No module named 'spconv_not_installed'"):
        register_into('brokenpcdet')  # their own import error, not a layout complaint
    with pytest.raises(TypeError, match='package or its import name'):
        register_into(42)
