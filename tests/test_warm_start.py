"""Warm start from an OpenPCDet PointPillars checkpoint made here from the real reference classes
(tests/reference_pcdet.py): the VFE is taken whole, everything else is left with its reason, and
tools/train.py --pretrained_model starts from it."""
import argparse
import copy
import logging
import shlex

import pytest
import torch
import yaml

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.processor import data_info_from_config
from pcdet_sot.integrations.warm_start import plan_warm_start, warm_start
from pcdet_sot.models import build_network
from plugin_packages import code_blocks
from reference_pcdet import REPO_ROOT, cuda_calls_on_cpu, openpcdet, openpcdet_config  # noqa: F401
from reference_pcdet import OPENPCDET_MODE, random_pillars, randomize_norms
from tool_utils import load_tool
from tiny_synthetic import make_tiny_dataset

SMALL_CAR = REPO_ROOT / 'cfgs' / 'synthetic_models' / 'pillartrack_small_car.yaml'
# pointpillar.yaml's VFE (PillarVFE, 64 filters) in our small tracker, in OpenPCDet's mode
PFE_64 = {'NAME': 'PillarVFE', 'NUM_FILTERS': [64], **OPENPCDET_MODE}
PE_PFE_64 = {'NUM_FILTERS': [64]}  # the config's PyramidPillarVFE, 4x wider input


@pytest.fixture(scope='module')
def pointpillars_ckpt(openpcdet, tmp_path_factory):
    """``(path, their detector)``: a PointPillars checkpoint as OpenPCDet's tools/train.py saves it
    (``checkpoint_state``: epoch, it, model_state, optimizer_state, version 'pcdet+<version>')."""
    from pcdet.datasets import DatasetTemplate
    from pcdet.models import build_network as build_detector

    cfg = openpcdet_config(openpcdet)
    dataset = DatasetTemplate(dataset_cfg=cfg.DATA_CONFIG, class_names=cfg.CLASS_NAMES, training=False)
    torch.manual_seed(0)
    with cuda_calls_on_cpu():
        detector = build_detector(model_cfg=cfg.MODEL, num_class=len(cfg.CLASS_NAMES), dataset=dataset)
    randomize_norms(detector.vfe)
    path = tmp_path_factory.mktemp('openpcdet') / 'pointpillar_7728.pth'
    torch.save({'epoch': 80, 'it': 0, 'model_state': detector.state_dict(), 'optimizer_state': None,
                'version': 'pcdet+' + openpcdet.__version__}, path)
    return path, detector


def tracker(vfe=None):
    """The small Car tracker, its VFE section updated with ``vfe`` (and the scatter's width)."""
    cfg = cfg_from_yaml_file(SMALL_CAR)
    cfg.MODEL.VFE.update(vfe or {})
    cfg.MODEL.MAP_TO_BEV.NUM_BEV_FEATURES = cfg.MODEL.VFE.NUM_FILTERS[-1]
    return build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG))


def test_vfe_taken_whole_and_the_rest_left_with_reasons(pointpillars_ckpt, caplog):
    path, detector = pointpillars_ckpt
    model = tracker(PFE_64)
    with caplog.at_level(logging.INFO, logger='pcdet_sot'):
        plan = warm_start(model, path, logger=logging.getLogger('pcdet_sot.test'))
    theirs = detector.state_dict()
    vfe_keys = sorted(k for k in theirs if k.startswith('vfe.'))
    assert sorted(plan['taken']) == ['vfe'] and sorted(plan['taken']['vfe']) == vfe_keys
    for key in vfe_keys:
        assert torch.equal(model.state_dict()[key], theirs[key]), key
    left = {(name, reason) for name, reason, _ in plan['left']}
    assert left == {('backbone_2d', 'not in the checkpoint'), ('neck', 'not in the checkpoint'),
                    ('head', 'not in the checkpoint'), ('backbone_2d', 'not in the tracker'),
                    ('dense_head', 'not in the tracker'), ('global_step', 'not in the tracker')}
    assert plan['warnings'] == []
    assert 'taken vfe: 6 tensors: vfe.pfn_layers.0.linear.weight' in caplog.text
    assert 'left dense_head (not in the tracker)' in caplog.text and 'left neck (not in the checkpoint)' in caplog.text

    # the point of it: our PFE now computes their PFE's features
    geometry = model.data_info
    batch = random_pillars(geometry['point_cloud_range'], geometry['voxel_size'], geometry['grid_size'],
                           num_pillars=300, max_points=32)
    their_vfe = copy.deepcopy(detector.vfe)
    their_vfe.voxel_x, their_vfe.voxel_y, their_vfe.voxel_z = (float(v) for v in geometry['voxel_size'])
    offsets = geometry['voxel_size'] / 2 + geometry['point_cloud_range'][:3]
    their_vfe.x_offset, their_vfe.y_offset, their_vfe.z_offset = (float(v) for v in offsets)
    model.vfe.eval()
    their_vfe.eval()
    with torch.no_grad():
        torch.testing.assert_close(model.vfe(dict(batch))['pillar_features'],
                                   their_vfe(dict(batch))['pillar_features'], rtol=0, atol=1e-5)


def test_vfe_of_the_other_mode_or_shape_is_named(pointpillars_ckpt, caplog):
    path, _ = pointpillars_ckpt
    plan = warm_start(tracker({'NAME': 'PillarVFE', 'NUM_FILTERS': [64]}), path)  # our default mode: a warning
    assert 'vfe' in plan['taken'] and len(plan['warnings']) == 1
    assert 'MODEL.VFE.ACTIVATION: ReLU and MODEL.VFE.MASK_PADDED_SLOTS: False' in plan['warnings'][0]
    model = tracker(PE_PFE_64)
    before = copy.deepcopy(model.state_dict())
    plan = plan_warm_start(model, torch.load(path, weights_only=True)['model_state'])
    assert plan['taken'] == {}
    (reason, keys), = [(r, k) for name, r, k in plan['left'] if name == 'vfe']
    assert reason == 'shape' and keys == ['vfe.pfn_layers.0.linear.weight: checkpoint (64, 10) vs tracker (64, 40)']
    warm_start(model, path)
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())  # not half loaded


def test_bad_checkpoint_files_are_named(tmp_path):
    model = tracker()
    with pytest.raises(FileNotFoundError, match='pretrained checkpoint not found: .*nope.pth'):
        warm_start(model, tmp_path / 'nope.pth')
    torch.save({'state_dict': {}}, tmp_path / 'other.pth')
    with pytest.raises(RuntimeError, match=r"other.pth holds no 'model_state' dict.*\['state_dict'\]"):
        warm_start(model, tmp_path / 'other.pth')
    torch.save({'model_state': {}, 'hook': argparse.Namespace(x=1)}, tmp_path / 'code.pth')
    with pytest.raises(RuntimeError, match='code.pth.*weights_only=True'):
        warm_start(model, tmp_path / 'code.pth')  # a pickled object is refused, not constructed


def test_docs_warm_start_command_starts_from_the_detector_vfe(pointpillars_ckpt, tmp_path):
    """docs/plugins.md's config and command: tools/train.py --pretrained_model with the checkpoint."""
    path, detector = pointpillars_ckpt
    blocks = code_blocks(REPO_ROOT / 'docs' / 'plugins.md')
    (command,) = [line for line in blocks['run:warm-start'].splitlines() if line.strip()]
    words = shlex.split(command)
    assert words[:2] == ['python', 'tools/train.py']
    _, tiny_cfg = make_tiny_dataset(tmp_path)
    doc_cfg = yaml.safe_load(blocks['file:pillartrack_openpcdet_pfe.yaml'])
    assert doc_cfg.pop('_BASE_CONFIG_') == 'cfgs/synthetic_models/pillartrack_small_car.yaml'
    assert doc_cfg['MODEL']['VFE'] == PFE_64  # the keys the tests above use
    cfg_file = tmp_path / 'pillartrack_openpcdet_pfe.yaml'  # the doc's file on the tiny data set
    cfg_file.write_text(yaml.safe_dump({'_BASE_CONFIG_': str(tiny_cfg), 'OPTIMIZATION': {'LR': 1e-6}, **doc_cfg}))
    args = [{'pillartrack_openpcdet_pfe.yaml': str(cfg_file), 'pointpillar_7728.pth': str(path)}.get(w, w)
            for w in words[2:]]
    saved, run_dir = load_tool('train').main(args + ['--output_root', str(tmp_path / 'out'), '--workers', '0',
                                             '--fix_random_seed', '--epochs', '1', '--max_iters_per_epoch', '1'])
    log = next(run_dir.glob('train_*.log')).read_text()
    assert f'warm start from {path}' in log and 'taken vfe: 6 tensors: vfe.pfn_layers.0.linear.weight' in log
    assert 'left dense_head (not in the tracker)' in log and 'not in OpenPCDet\'s mode' not in log
    trained = torch.load(saved[-1], weights_only=True)['model_state']
    theirs = detector.state_dict()['vfe.pfn_layers.0.linear.weight']
    fresh = tracker(PFE_64).state_dict()['vfe.pfn_layers.0.linear.weight']
    assert torch.allclose(trained['vfe.pfn_layers.0.linear.weight'], theirs, atol=1e-4)  # one step at LR 1e-6
    assert not torch.allclose(fresh, theirs, atol=1e-2)
