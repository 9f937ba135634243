"""Our modules inside the real OpenPCDet PointPillars detector (reference tree of
../shared/reference): its ``pointpillar.yaml`` built by its own ``Detector3DTemplate.build_networks``
with our PE-PFE as VFE, or our PVTv2Siamese as BACKBONE_2D, trained one step (its anchor head's
loss, backward) on a real KITTI scan with real labels."""
import copy

import numpy as np
import pytest
import torch
import yaml

from pcdet_sot.datasets.kitti.reader import read_calib, read_tracking_labels, read_velodyne
from pcdet_sot.datasets.processor import Pillarizer
from pcdet_sot.integrations.openpcdet import register_into
from pcdet_sot.models.backbones_2d import PVTv2Siamese
from pcdet_sot.models.vfe import PyramidPillarVFE
from plugin_packages import code_blocks
from reference_pcdet import OPENPCDET_ROOT, REPO_ROOT, cuda_calls_on_cpu, openpcdet, openpcdet_config  # noqa: F401

DOC = REPO_ROOT / 'docs' / 'plugins.md'

# pointpillar.yaml's model section as it is; the data range is cut to 20.48 x 20.48 m in front
# of the car (128 x 128 pillars instead of 432 x 496) so that a CPU step takes seconds
SMALL_RANGE = [0.0, -10.24, -3.0, 20.48, 10.24, 1.0]


def doc_sections(name):
    """A ``MODEL`` sections block of docs/plugins.md (YAML, to merge into pointpillar.yaml)."""
    return yaml.safe_load(code_blocks(DOC)[f'file:{name}'])['MODEL']


@pytest.fixture(scope='module')
def pointpillar(openpcdet):
    """``(config, DatasetTemplate)`` of the real pointpillar.yaml, range cut to SMALL_RANGE."""
    from pcdet.datasets import DatasetTemplate

    register_into(openpcdet, names=['PyramidPillarVFE', 'PVTv2Siamese'])  # their PillarVFE etc. stay
    cfg = openpcdet_config(openpcdet)
    cfg.DATA_CONFIG.POINT_CLOUD_RANGE = SMALL_RANGE
    dataset = DatasetTemplate(dataset_cfg=cfg.DATA_CONFIG, class_names=cfg.CLASS_NAMES, training=False)
    return cfg, dataset


def build_pointpillar(cfg, dataset, sections):
    """Their ``PointPillar`` detector (its ``__init__`` runs ``build_networks``), with ``sections``
    merged into the MODEL config by their own ``merge_new_config``."""
    from pcdet.config import merge_new_config
    from pcdet.models import build_network

    model_cfg = copy.deepcopy(cfg.MODEL)
    merge_new_config(model_cfg, copy.deepcopy(sections))
    with cuda_calls_on_cpu():
        return build_network(model_cfg=model_cfg, num_class=len(cfg.CLASS_NAMES), dataset=dataset)


@pytest.fixture(scope='module')
def kitti_batch(kitti_root, pointpillar):
    """KITTI tracking sequence 0000, frame 0 (the one shared scan) and its mirror image in y, as
    their collate makes a batch: pillars on pointpillar.yaml's grid (our Pillarizer, OpenPCDet's
    layout) and the labels of their classes as ``gt_boxes`` (class index + 1 last)."""
    from pcdet.datasets import DatasetTemplate

    cfg, dataset = pointpillar
    proc = cfg.DATA_CONFIG.DATA_PROCESSOR[-1]
    pillarize = Pillarizer(proc.VOXEL_SIZE, SMALL_RANGE, proc.MAX_POINTS_PER_VOXEL, proc.MAX_NUMBER_OF_VOXELS.test)
    assert np.array_equal(pillarize.grid_size, dataset.grid_size)
    calib = read_calib(kitti_root / 'calib' / '0000.txt')
    points = read_velodyne(kitti_root / 'velodyne' / '0000' / '000000.bin')
    boxes = np.array([np.r_[lab.box_lidar, cfg.CLASS_NAMES.index(lab.type) + 1]
                      for lab in read_tracking_labels(kitti_root / 'label_02' / '0000.txt', calib)
                      if lab.frame == 0 and lab.type in cfg.CLASS_NAMES
                      and SMALL_RANGE[0] < lab.box_lidar[0] < SMALL_RANGE[3]
                      and SMALL_RANGE[1] < lab.box_lidar[1] < SMALL_RANGE[4]], dtype=np.float32).reshape(-1, 8)
    mirror_points, mirror_boxes = points.copy(), boxes.copy()
    mirror_points[:, 1] *= -1
    mirror_boxes[:, 1] *= -1
    mirror_boxes[:, 6] *= -1
    samples = [dict(pillarize(p), gt_boxes=b) for p, b in ((points, boxes), (mirror_points, mirror_boxes))]
    assert len(boxes) and all(len(s['voxels']) > 1000 for s in samples)
    return DatasetTemplate.collate_batch(samples)


def train_step(detector, numpy_batch):
    """Their load_data_to_gpu (CPU here), their forward with the anchor head's loss, backward."""
    from pcdet.models import load_data_to_gpu

    batch = dict(numpy_batch)
    detector.train()
    with cuda_calls_on_cpu():
        load_data_to_gpu(batch)  # every array -> float tensor, voxel_coords included
        ret_dict, tb_dict, _ = detector(batch)
    ret_dict['loss'].backward()
    return batch, ret_dict['loss'], tb_dict


def test_pointpillar_yaml_with_our_pyramid_vfe_trains_a_step(pointpillar, kitti_batch):
    cfg, dataset = pointpillar
    sections = doc_sections('pointpillar_pe_pfe_sections.yaml')
    assert sections['VFE']['NAME'] == 'PyramidPillarVFE'
    torch.manual_seed(0)
    detector = build_pointpillar(cfg, dataset, sections)
    assert [type(m).__name__ for m in detector.module_list] == \
        ['PyramidPillarVFE', 'PointPillarScatter', 'BaseBEVBackbone', 'AnchorHeadSingle']
    assert type(detector.vfe) is PyramidPillarVFE
    assert type(detector.module_list[1]).__module__.startswith('pcdet.')  # theirs
    assert detector.vfe.pfn_layers[0].linear.in_features == 10 * 4  # 10 PFE channels x (BITS + 1)

    batch, loss, tb_dict = train_step(detector, kitti_batch)
    assert batch['voxel_coords'].dtype == torch.float32
    nx, ny, _ = dataset.grid_size
    assert batch['spatial_features'].shape == (2, 64, ny, nx)
    assert batch['spatial_features_2d'].shape == (2, 384, ny // 2, nx // 2)
    assert torch.isfinite(loss) and loss > 0 and tb_dict['rpn_loss_loc'] > 0  # real boxes matched anchors
    for name, param in detector.vfe.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name  # the detector's loss reaches our VFE


def test_pvt_v2_siamese_is_an_openpcdet_backbone_2d(pointpillar, kitti_batch):
    cfg, dataset = pointpillar
    torch.manual_seed(0)
    detector = build_pointpillar(cfg, dataset, doc_sections('pointpillar_pvt_sections.yaml'))
    assert type(detector.backbone_2d) is PVTv2Siamese
    assert detector.backbone_2d.num_bev_features == 32  # the first stage's width, read by build_dense_head
    assert detector.dense_head.conv_cls.in_channels == 32

    batch, loss, _ = train_step(detector, kitti_batch)
    nx, ny, _ = dataset.grid_size
    maps = batch['multi_scale_features']
    assert [tuple(m.shape) for m in maps] == [(2, 32, ny // 2, nx // 2), (2, 64, ny // 4, nx // 4)]
    assert batch['spatial_features_2d'] is maps[0]
    assert torch.isfinite(loss)
    grads = [p.grad for p in detector.backbone_2d.patch_embeds[0].parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in grads)
    unused = [p.grad for p in detector.backbone_2d.patch_embeds[1].parameters()]
    assert all(g is None for g in unused)  # the second stage feeds no head here


def test_spatial_features_2d_level_picks_the_stage():
    small_pvt = doc_sections('pointpillar_pvt_sections.yaml')['BACKBONE_2D']
    backbone = PVTv2Siamese(model_cfg=dict(small_pvt, SPATIAL_FEATURES_2D_LEVEL=1), input_channels=64)
    assert backbone.num_bev_features == 64
    out = backbone({'spatial_features': torch.zeros(1, 64, 32, 32)})
    assert out['spatial_features_2d'] is out['multi_scale_features'][1]
    with pytest.raises(ValueError, match=r'SPATIAL_FEATURES_2D_LEVEL=2 is not a stage index \(the config has 2'):
        PVTv2Siamese(model_cfg=dict(small_pvt, SPATIAL_FEATURES_2D_LEVEL=2), input_channels=64)


def test_docs_example_register_into_runs(pointpillar, capsys):
    from pcdet.models.backbones_3d import vfe

    from pcdet_sot.models.vfe import PillarVFE

    theirs = vfe.__all__['PillarVFE']
    exec(compile(code_blocks(DOC)['run:register-into'], 'docs/plugins.md#register-into', 'exec'), {})
    assert vfe.__all__['PyramidPillarVFE'] is PyramidPillarVFE and vfe.__all__['SotPillarVFE'] is PillarVFE
    assert vfe.__all__['PillarVFE'] is theirs and theirs.__module__ == 'pcdet.models.backbones_3d.vfe.pillar_vfe'
    printed = capsys.readouterr().out
    assert "pcdet.models.backbones_2d.__all__ {'SotPVTv2Siamese': 'inserted'}" in printed


def test_docs_example_pointpillar_with_ours_runs(pointpillar, capsys, monkeypatch):
    monkeypatch.chdir(OPENPCDET_ROOT / 'tools')  # where OpenPCDet's config paths start
    with cuda_calls_on_cpu():
        exec(compile(code_blocks(DOC)['run:pointpillar-with-ours'], 'docs/plugins.md#pointpillar-with-ours',
                     'exec'), {})
    assert capsys.readouterr().out.strip() == \
        "['PyramidPillarVFE', 'PointPillarScatter', 'BaseBEVBackbone', 'AnchorHeadSingle']"
