"""The inference fast path (pcdet_sot/inference): same outputs as the model's own forward."""
import copy

import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets import KittiTrackingDataset
from pcdet_sot.inference.parity import (box_differences, jittered_samples, randomize_untrained_layers,
                                       reference_outputs, runner_parity)
from pcdet_sot.inference.pfn import pfn_dense, pfn_valid_points
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.models.model_utils.dummy_inputs import random_branch
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.tracking.builder import build_model, build_processor
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

SMALL = {'pillartrack': 'cfgs/synthetic_models/pillartrack_small_car.yaml',
         'smat': 'cfgs/synthetic_models/smat_small_car.yaml'}
INFO = dict(point_cloud_range=np.array([-3.2, -3.2, -3.0, 3.2, 3.2, 1.0], np.float32),
            voxel_size=np.array([0.1, 0.1, 4.0], np.float32), grid_size=np.array([64, 64, 1]), num_point_features=4)


@pytest.mark.parametrize('cls, filters', [(PillarVFE, [64]), (PillarVFE, [32, 64]), (PyramidPillarVFE, [64])])
def test_inference_pfn_equals_the_layers(cls, filters):
    torch.manual_seed(0)
    vfe = cls(EasyDict(NUM_FILTERS=filters), 4, INFO['voxel_size'], INFO['point_cloud_range'])
    randomize_untrained_layers(vfe, seed=1)
    vfe.eval()
    branch = random_branch(INFO, [200], 32, np.random.default_rng(0))
    branch['voxel_num_points'][:7] = 0  # pillars without points (as padding is)
    branch['voxels'][:7] = 0
    with torch.no_grad():
        expected = vfe(dict(branch))['pillar_features']
        features, mask = vfe.point_features(branch)
        sparse = pfn_valid_points(vfe.pfn_layers, features, mask)
        dense = pfn_dense(vfe.pfn_layers, features, mask)
    assert expected.abs().max() > 0.1 and (expected[:7] == 0).all()
    torch.testing.assert_close(sparse, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(dense, expected, atol=1e-5, rtol=1e-5)


def test_options_from_config():
    assert FastPathOptions.from_config({}) == FastPathOptions()
    assert FastPathOptions.from_config({'FAST_PATH': False}) == FastPathOptions.reference()
    opts = FastPathOptions.from_config({'FAST_PATH': {'BF16': True, 'BF16_MODULES': ['head'], 'SPARSE_VFE': False}})
    assert opts.bf16 and opts.bf16_modules == ('head',) and not opts.sparse_vfe and opts.cache_template
    with pytest.raises(KeyError, match='valid: INFERENCE_MODE'):
        FastPathOptions.from_config({'FAST_PATH': {'FUSED_PFN': True}})


@pytest.fixture(scope='module')
def real_frame(kitti_root):
    cfg = cfg_from_yaml_file(SMALL['pillartrack'])
    data_cfg = copy.deepcopy(cfg.DATA_CONFIG)
    data_cfg.SPLITS = {'test': [0]}
    frames = KittiTrackingDataset(data_cfg, 'test', root_path=kitti_root)
    ann = frames.get_frame('0000', 0)
    return frames.get_points('0000', 0), ann['boxes'][list(ann['names']).index('Van')]


@pytest.fixture(scope='module', params=sorted(SMALL))
def network(request):
    cfg = cfg_from_yaml_file(SMALL[request.param])
    torch.manual_seed(0)
    model = randomize_untrained_layers(build_model(cfg, None, torch.device('cpu')), seed=2)
    return cfg, model, build_processor(cfg.DATA_CONFIG)


def _samples(processor, points, box, count=4):
    return jittered_samples(processor, points, box, count)


def test_fast_path_matches_the_model_on_a_real_frame(real_frame, network):
    cfg, model, processor = network
    samples = _samples(processor, *real_frame)
    for options in (FastPathOptions(), FastPathOptions.reference()):
        diff = runner_parity(model, TorchRunner(model, options), samples)
        assert diff['centre'] < 1e-5 and diff['heading'] < 1e-5 and diff['score'] < 1e-6, (options, diff)
        assert diff['foreground_agree'] == 1.0
    # the check can fail: the same samples through a slightly different network do differ
    other = copy.deepcopy(model)
    with torch.no_grad():
        weight = other.backbone_2d.patch_embeds[0].proj.weight
        weight.add_(torch.randn(weight.shape, generator=torch.Generator().manual_seed(0)) * 1e-2 * weight.std())
    boxes, _, _ = reference_outputs(other, samples)
    assert box_differences(boxes, reference_outputs(model, samples)[0])['centre'] > 1e-4


def test_bf16_autocasts_the_chosen_modules(real_frame, network):
    cfg, model, processor = network
    dtypes = {}
    hooks = [model.backbone_2d.register_forward_hook(
                 lambda m, i, o: dtypes.__setitem__('backbone', o['multi_scale_features'][0].dtype)),
             model.neck.register_forward_hook(lambda m, i, o: dtypes.__setitem__('neck', o['fused_features'][0].dtype))]
    try:
        sample = _samples(processor, *real_frame, count=1)
        boxes, _, _, _ = TorchRunner(model, FastPathOptions(bf16=True)).predict(sample)
    finally:
        for h in hooks:
            h.remove()
    assert dtypes == {'backbone': torch.float32, 'neck': torch.bfloat16} and np.isfinite(boxes).all()


def _tracker_run(model, processor, points, box, mode, options, frames=4):
    """Boxes of ``frames`` steps on the scan moved a little each frame, the tracker, and how
    many steps had a new template (a key unlike the previous step's)."""
    tracker = OnlineTracker(model, processor, mode, runner=TorchRunner(model, options))
    tracker.init(points, box)
    shift = np.array([0.15, -0.1, 0.0, 0.0], np.float32)
    boxes, keys = [], []
    for k in range(1, frames + 1):
        keys.append(tracker.template_key())
        boxes.append(tracker.track(points + k * shift))
    new_templates = sum(1 for i, key in enumerate(keys) if i == 0 or key != keys[i - 1])
    return np.stack(boxes), tracker, new_templates


@pytest.mark.parametrize('mode', ['first', 'first_and_previous'])
def test_template_cache_is_exact_and_skips_the_template_branch(real_frame, network, mode):
    cfg, model, processor = network
    points, box = real_frame
    calls = []
    hook = model.backbone_2d.register_forward_hook(lambda m, i, o: calls.append(o['spatial_features'].shape[0]))
    try:
        cached, tracker, new_templates = _tracker_run(model, processor, points, box, mode, FastPathOptions())
        with_cache = len(calls)
        calls.clear()
        plain, _, _ = _tracker_run(model, processor, points, box, mode, FastPathOptions(cache_template=False))
        without = len(calls)
    finally:
        hook.remove()
    np.testing.assert_array_equal(cached, plain)
    assert without == 8  # 4 frames x (template + search)
    # the template branch runs only when the template changed: once in mode first; in
    # first_and_previous again from the second step on (the previous crop joins the template)
    assert new_templates == 1 if mode == 'first' else new_templates > 1
    assert with_cache == 4 + new_templates
    assert tracker.template_cache is not None
    if mode == 'first':
        assert tracker.template_cache[0] == tracker.template_key() == (0,)


def test_batched_trackers_with_mixed_cache_hits(real_frame, network):
    cfg, model, processor = network
    points, box = real_frame
    boxes = [box, box + np.r_[0.4, -0.3, 0, 0, 0, 0, 0.1]]
    runner = TorchRunner(model)
    single = [OnlineTracker(model, processor, m, runner=runner) for m in ('first', 'first_and_previous')]
    batched = [OnlineTracker(model, processor, m, runner=runner) for m in ('first', 'first_and_previous')]
    for t, b in zip(single + batched, boxes + boxes):
        t.init(points, b)
    shift = np.array([0.1, 0.05, 0.0, 0.0], np.float32)
    for k in range(1, 4):
        scan = points + k * shift
        one = [t.track(scan) for t in single]
        many = track_batch(batched, [scan, scan])
        np.testing.assert_allclose(np.stack(one), np.stack(many), atol=1e-4)
