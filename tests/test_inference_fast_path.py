"""The inference fast path (pcdet_sot/inference): same outputs as the model's own forward."""
import copy
import re
import warnings
from dataclasses import fields, replace

import numpy as np
import pytest
import torch
import torch.nn as nn
from easydict import EasyDict

from pcdet_sot.config import ROOT_DIR, cfg_from_list, cfg_from_yaml_file
from pcdet_sot.datasets import KittiTrackingDataset
from pcdet_sot.inference.parity import (box_differences, jittered_samples, randomize_untrained_layers,
                                       reference_outputs, runner_parity)
from pcdet_sot.inference.pfn import pfn_dense, pfn_valid_points
from pcdet_sot.inference.quantize import quantize_linear_int8
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner, pillar_vfe_family, sparse_vfe_applies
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


@pytest.mark.parametrize('filters', [[64], [32, 64]])
def test_openpcdet_mode_dense_pfn_keeps_padded_slots_and_sparse_pfn_is_off(filters):
    """ACTIVATION ReLU / MASK_PADDED_SLOTS False (OpenPCDet's PFN): the export form keeps every
    slot in the max as the layers do; the valid-points form cannot, so the runner does not use it."""
    torch.manual_seed(0)
    vfe = PillarVFE(EasyDict(NUM_FILTERS=filters, ACTIVATION='ReLU', MASK_PADDED_SLOTS=False), 4,
                    INFO['voxel_size'], INFO['point_cloud_range'])
    randomize_untrained_layers(vfe, seed=1)
    vfe.eval()
    branch = random_branch(INFO, [200], 32, np.random.default_rng(0))
    with torch.no_grad():
        expected = vfe(dict(branch))['pillar_features']
        features, mask = vfe.point_features(branch)
        dense = pfn_dense(vfe.pfn_layers, features, mask)
        sparse = pfn_valid_points(vfe.pfn_layers, features, mask)
    torch.testing.assert_close(dense, expected, atol=1e-5, rtol=1e-5)
    assert (sparse - expected).abs().max() > 1e-3  # padded slots win the max for some channels
    assert pillar_vfe_family(vfe) and not sparse_vfe_applies(vfe)


def test_options_from_config():
    assert FastPathOptions.from_config({}) == FastPathOptions()
    assert FastPathOptions.from_config({'FAST_PATH': False}) == FastPathOptions.reference()
    opts = FastPathOptions.from_config({'FAST_PATH': {'PRECISION': 'bf16', 'SPARSE_VFE': False}})
    assert opts.bf16 and not opts.int8 and not opts.sparse_vfe and opts.cache_template
    with pytest.raises(KeyError, match='valid: SPARSE_VFE'):
        FastPathOptions.from_config({'FAST_PATH': {'FUSED_PFN': True}})
    opts = FastPathOptions.from_config({'FAST_PATH': {'PRECISION': 'int8'}})
    assert opts.int8 and not opts.bf16
    assert FastPathOptions().precision == FastPathOptions.reference().precision == 'fp32'
    with pytest.raises(ValueError, match="PRECISION 'fp16' is not a precision; valid: fp32, bf16, int8"):
        FastPathOptions(precision='fp16')


MODEL_CFGS = sorted(str(p.relative_to(ROOT_DIR)) for p in (ROOT_DIR / 'cfgs').glob('*_models/*.yaml')
                    if re.search(r'^(MODEL|_BASE_CONFIG_):', p.read_text(), re.M))   # not the section fragments
SHIPPED_FAST_PATH = {'DENSE_ENGINE': 'mixed'}   # what every shipped config sets apart from FastPathOptions' defaults


@pytest.mark.parametrize('cfg_file', MODEL_CFGS)
def test_every_fast_path_key_can_be_set_from_the_command_line(cfg_file):
    """--set only changes keys a config holds: the base config lists every TEST.FAST_PATH key, with
    the option's default but SHIPPED_FAST_PATH, measured per family (the README tells users to
    --set DENSE_ENGINE, PRECISION, ...)."""
    cfg = cfg_from_yaml_file(ROOT_DIR / cfg_file)
    held = cfg.TEST.FAST_PATH
    defaults = FastPathOptions()
    for field in fields(FastPathOptions):
        key = field.name.upper()
        assert key in held, f'{cfg_file}: TEST.FAST_PATH has no {key}'
        default = SHIPPED_FAST_PATH.get(key, getattr(defaults, field.name))
        assert (tuple(held[key]) if isinstance(default, tuple) else held[key]) == default, key
    cfg_from_list(['TEST.FAST_PATH.DENSE_ENGINE', 'onnxruntime', 'TEST.FAST_PATH.PRECISION', 'int8',
                   'TEST.FAST_PATH.BATCH_THREADS', '1'], cfg)
    opts = FastPathOptions.from_config(cfg.TEST)
    assert (opts.dense_engine, opts.precision, opts.batch_threads) == ('onnxruntime', 'int8', 1)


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
        # heading (rad): rounding of the stacked branches' GEMMs reached 1.1e-5 on an AVX-512 host
        assert diff['centre'] < 1e-5 and diff['heading'] < 3e-5 and diff['score'] < 1e-6, (options, diff)
        assert diff['foreground_agree'] == 1.0
    # the check can fail: the same samples through a slightly different network do differ
    other = copy.deepcopy(model)
    with torch.no_grad():
        weight = other.backbone_2d.patch_embeds[0].proj.weight
        weight.add_(torch.randn(weight.shape, generator=torch.Generator().manual_seed(0)) * 1e-2 * weight.std())
    boxes, _, _ = reference_outputs(other, samples)
    assert box_differences(boxes, reference_outputs(model, samples)[0])['centre'] > 1e-4


def test_bf16_autocasts_the_chosen_modules(real_frame, network, native_bf16):
    cfg, model, processor = network
    dtypes = {}
    head_out = {}
    hooks = [model.backbone_2d.register_forward_hook(
                 lambda m, i, o: dtypes.__setitem__('backbone', o['multi_scale_features'][0].dtype)),
             model.neck.register_forward_hook(lambda m, i, o: dtypes.__setitem__('neck', o['fused_features'][0].dtype)),
             model.head.decoder[-1].register_forward_hook(lambda m, i, o: dtypes.__setitem__('decoder', o.dtype)),
             model.head.register_forward_hook(lambda m, i, o: head_out.update(o['head_outputs']))]
    try:
        sample = _samples(processor, *real_frame, count=1)
        boxes, _, _, _ = TorchRunner(model, FastPathOptions(precision='bf16')).predict(sample)
    finally:
        for h in hooks:
            h.remove()
    assert dtypes == {'backbone': torch.float32, 'neck': torch.bfloat16, 'decoder': torch.bfloat16}
    assert np.isfinite(boxes).all()
    # the head's box arithmetic stays fp32 under autocast: coordinates, logits and the decoded box
    # (the size is the template's, exactly; in bf16 a 4.5 m length rounds by up to 16 mm)
    for key in ('enc_coords', 'enc_logits', 'dec_coords', 'dec_logits'):
        assert head_out[key].dtype == torch.float32, key
    np.testing.assert_array_equal(boxes[0, 3:6], np.asarray(real_frame[1][3:6], np.float32))


def test_bf16_batch_of_two(real_frame, network, native_bf16):
    """BF16 on neck and head, a batch of 2: finite boxes and scores."""
    cfg, model, processor = network
    boxes, fg, scores, _ = TorchRunner(model, FastPathOptions(precision='bf16')).predict(_samples(processor, *real_frame,
                                                                                          count=2))
    assert np.isfinite(boxes).all() and np.isfinite(scores).all()


# -- int8 ----------------------------------------------------------------------------------------
def _linear_types(model):
    return {name: type(m) for name, m in model.named_modules() if isinstance(m, nn.Linear)}


def _quantized(module):
    return [name for name, m in module.named_modules() if isinstance(m, torch.ao.nn.quantized.dynamic.Linear)]


def test_int8_quantizes_a_copy_once(real_frame, network):
    cfg, model, processor = network
    state = {k: v.clone() for k, v in model.state_dict().items()}
    types = _linear_types(model)
    assert types and set(types.values()) == {nn.Linear}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        runner = TorchRunner(model, FastPathOptions(precision='int8'))
    assert not [w for w in caught if 'quantiz' in str(w.message)], [str(w.message)[:80] for w in caught]
    quantized = runner.model
    runner.predict(_samples(processor, *real_frame, count=2))
    assert runner.model is quantized and runner.given_model is model and quantized is not model
    # the caller's model is untouched: float Linear layers, the same parameters and buffers
    assert _linear_types(model) == types
    assert model.state_dict().keys() == state.keys()
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())
    # the copy: Linear layers of backbone, neck and head in int8, except the head's output layers
    assert all(_quantized(getattr(quantized, name)) for name in ('backbone_2d', 'neck', 'head'))
    assert not _quantized(quantized.vfe)
    assert all(type(layer) is nn.Linear for layer in quantized.head.fp32_output_layers())
    # runners advance trackers together only with the same int8 setting (track_batch's check)
    assert runner.signature() == TorchRunner(model, FastPathOptions(precision='int8')).signature()
    assert runner.signature() != TorchRunner(model).signature()
    points, box = real_frame
    trackers = [OnlineTracker(model, processor, runner=r) for r in (runner, TorchRunner(model))]
    for t in trackers:
        t.init(points, box)
    with pytest.raises(ValueError, match='runner settings'):
        track_batch(trackers, [points, points])


def test_int8_errors(network, native_bf16):
    cfg, model, processor = network
    with pytest.raises(ValueError, match='PRECISION int8: dynamic int8 quantization runs on the CPU only'):
        TorchRunner(model, FastPathOptions(precision='int8'), device='cuda')
    with pytest.raises(ValueError, match='PRECISION int8: no nn.Linear layer to quantize in map_to_bev'):
        quantize_linear_int8(model, ('map_to_bev',))

    class WholeModel(nn.Module):  # not step by step: PRECISION applies to the whole network
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, batch_dict):
            return self.inner(batch_dict)

    whole = WholeModel(model)
    assert _quantized(TorchRunner(whole, FastPathOptions(precision='int8')).model.inner.vfe)  # everything, the VFE too


@pytest.fixture(scope='module')
def trained():
    """The shipped small PillarTrack Car weights: scores separate the queries (random weights tie)."""
    cfg = cfg_from_yaml_file(SMALL['pillartrack'])
    model = build_model(cfg, ROOT_DIR / 'checkpoints' / 'synthetic' / 'pillartrack_small_car.pth', torch.device('cpu'))
    return model, build_processor(cfg.DATA_CONFIG)


def test_int8_boxes_are_close_to_fp32(real_frame, trained):
    """Per call, int8 (backbone, neck, head) vs the fp32 forward on 8 pairs of the real scan:
    box centres within 5 cm on all pairs but one (int8 rounding can make a neighbouring query
    win where two score nearly alike), scores within 1e-2, the same foreground decisions,
    sizes exact."""
    model, processor = trained
    samples = _samples(processor, *real_frame, count=8)
    ref_boxes, ref_fg, ref_scores = reference_outputs(model, samples)
    runner = TorchRunner(model, FastPathOptions(precision='int8'))
    outs = [runner.predict([s]) for s in samples]
    boxes = np.concatenate([o[0] for o in outs])
    centre = np.abs(boxes[:, :3] - ref_boxes[:, :3]).max(axis=1)
    assert np.sort(centre)[-2] < 0.05, centre
    assert centre.max() > 1e-5  # the int8 network did run
    assert np.abs(np.concatenate([o[2] for o in outs]) - ref_scores).max() < 1e-2
    assert (np.concatenate([o[1] for o in outs]) == ref_fg).all()
    np.testing.assert_array_equal(boxes[:, 3:6], ref_boxes[:, 3:6])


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
        eager = FastPathOptions(dense_engine='eager')   # the hook counts calls of the eager backbone module
        cached, tracker, new_templates = _tracker_run(model, processor, points, box, mode, eager)
        with_cache = sum(calls)  # maps through the backbone (one stacked call per step: STACK_BRANCHES)
        calls.clear()
        plain, _, _ = _tracker_run(model, processor, points, box, mode, replace(eager, cache_template=False))
        without = sum(calls)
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
