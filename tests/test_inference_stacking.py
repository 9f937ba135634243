"""The cheaper forms of the inference fast path (issue 18): stacked branches, the VFE on the
valid points, the spatial reduction as one matrix product, denormals flushed."""
import numpy as np
import pytest
import torch
import torch.nn as nn
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.inference.parity import jittered_samples, randomize_untrained_layers
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner, stack_branch_dicts
from pcdet_sot.models.backbones_2d.pvt_v2 import patch_conv
from pcdet_sot.models.model_utils.dummy_inputs import random_branch
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.tracking.builder import build_model, build_processor
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

from stand_in_net import CentroidNet, car_box, car_scan, toy_processor

CENTRE = np.array([12.0, 3.0, -0.8])
CFG = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
INFO = dict(point_cloud_range=np.array([-3.2, -3.2, -3.0, 3.2, 3.2, 1.0], np.float32),
            voxel_size=np.array([0.1, 0.1, 4.0], np.float32), grid_size=np.array([64, 64, 1]), num_point_features=4)


@pytest.mark.parametrize('cls, extra', [(PillarVFE, {}), (PillarVFE, {'WITH_DISTANCE': True}),
                                        (PillarVFE, {'USE_ABSLOTE_XYZ': False}), (PyramidPillarVFE, {})])
def test_valid_point_features_are_the_valid_rows_of_point_features(cls, extra):
    vfe = cls(EasyDict(NUM_FILTERS=[32], **extra), 4, INFO['voxel_size'], INFO['point_cloud_range'])
    branch = random_branch(INFO, [150], 16, np.random.default_rng(3))
    branch['voxel_num_points'][:5] = 0
    features, mask = vfe.point_features(branch)
    rows, pillar_index = vfe.valid_point_features(branch)
    assert rows.shape[0] == int(mask.sum()) > 0
    np.testing.assert_array_equal(pillar_index.numpy(), mask.nonzero()[:, 0].numpy())
    torch.testing.assert_close(rows, features[mask], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize('ch, out, k, side', [(32, 32, 8, 8), (16, 24, 2, 6), (8, 8, 4, 8)])
def test_patch_conv_is_the_strided_conv(ch, out, k, side):
    torch.manual_seed(0)
    conv = nn.Conv2d(ch, out, k, k)
    fmap = torch.randn(3, ch, side, side)
    expected = conv(fmap).flatten(2).transpose(1, 2)
    torch.testing.assert_close(patch_conv(fmap, conv), expected, atol=1e-5, rtol=1e-5)


def test_stack_branch_dicts_numbers_the_samples_on():
    a = dict(voxels=torch.zeros(2, 4, 4), voxel_num_points=torch.tensor([1, 2]),
             voxel_coords=torch.tensor([[0, 0, 1, 1], [1, 0, 2, 2]]), batch_size=2)
    b = dict(voxels=torch.ones(1, 4, 4), voxel_num_points=torch.tensor([3]),
             voxel_coords=torch.tensor([[0, 0, 5, 5]]), batch_size=1)
    out = stack_branch_dicts([a, b])
    assert out['batch_size'] == 3
    assert out['voxel_coords'][:, 0].tolist() == [0, 1, 2]
    assert out['voxel_coords'][2, 2:].tolist() == [5, 5] and out['voxel_num_points'].tolist() == [1, 2, 3]


@pytest.fixture(scope='module')
def network():
    cfg = cfg_from_yaml_file(CFG)
    torch.manual_seed(0)
    model = randomize_untrained_layers(build_model(cfg, None, torch.device('cpu')), seed=2)
    return model, build_processor(cfg.DATA_CONFIG)


@pytest.mark.parametrize('num', [1, 3])
def test_stacked_branches_give_the_unstacked_boxes_in_one_backbone_call(network, num):
    model, processor = network
    scan, box = car_scan(CENTRE), car_box(CENTRE)
    calls = []
    hook = model.backbone_2d.register_forward_hook(lambda m, i, o: calls.append(o['spatial_features'].shape[0]))
    results = {}
    try:
        for stack in (True, False):
            runner = TorchRunner(model, FastPathOptions(stack_branches=stack, cache_template=False, dense_engine='eager'))
            trackers = [OnlineTracker(model, processor, runner=runner) for _ in range(num)]
            for t in trackers:
                t.init(scan, box)
            calls.clear()
            results[stack] = np.stack(track_batch(trackers, [scan + np.float32([0.1, 0, 0, 0])] * num))
            results[stack, 'calls'] = list(calls)
    finally:
        hook.remove()
    assert results[True, 'calls'] == [2 * num] and results[False, 'calls'] == [num, num]
    np.testing.assert_allclose(results[True], results[False], atol=1e-4)


def test_stacked_and_per_branch_network_outputs_agree(network):
    model, processor = network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 4)
    stacked = TorchRunner(model, FastPathOptions()).predict(samples)
    plain = TorchRunner(model, FastPathOptions(stack_branches=False)).predict(samples)
    np.testing.assert_allclose(stacked[0], plain[0], atol=1e-4)
    np.testing.assert_allclose(stacked[2], plain[2], atol=1e-5)


def test_a_cpu_runner_flushes_denormals_unless_told_not_to(network):
    model, _ = network
    try:
        torch.set_flush_denormal(False)
        tiny = torch.tensor([1e-39], dtype=torch.float32)   # below float32's smallest normal (1.2e-38)
        TorchRunner(model, FastPathOptions(flush_denormal=False))
        assert (tiny * 1.0).item() != 0.0
        TorchRunner(model, FastPathOptions())
        assert (tiny * 1.0).item() == 0.0
    finally:
        torch.set_flush_denormal(False)


def test_the_before_path_of_bench_speed_runs_the_old_forms_and_agrees(network):
    from tool_utils import load_tool

    bench = load_tool('bench_speed')
    model, processor = network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 3)
    calls = []
    hook = model.backbone_2d.register_forward_hook(lambda m, i, o: calls.append(o['spatial_features'].shape[0]))
    convs = []
    sr = next(m for m in model.backbone_2d.modules() if getattr(m, 'sr_ratio', 1) > 1).sr
    conv_hook = sr.register_forward_hook(lambda m, i, o: convs.append(1))
    try:
        before = bench.BeforeRunner(model).predict(samples)
    finally:
        hook.remove()
        conv_hook.remove()
        torch.set_flush_denormal(False)
    today = TorchRunner(model, FastPathOptions()).predict(samples)
    assert calls == [3, 3] and convs  # two branch calls, the reduction through the conv module
    assert bench.pvt_v2.patch_conv is patch_conv  # restored
    np.testing.assert_allclose(before[0], today[0], atol=1e-4)


def test_torchscript_graphs_agree_with_the_eager_modules_and_are_traced_once_per_shape(network, monkeypatch):
    from pcdet_sot.inference import graphs

    model, processor = network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 3)
    runner = TorchRunner(model, FastPathOptions())
    eager = TorchRunner(model, FastPathOptions(dense_engine='eager'))
    assert eager.graphs is None and runner.graphs.backbone_applies and runner.graphs.pair_applies
    for batch in ([samples[0]], [samples[1]], samples):
        scripted, plain = runner.predict(batch), eager.predict(batch)
        np.testing.assert_allclose(scripted[0], plain[0], atol=1e-5)
        np.testing.assert_allclose(scripted[2], plain[2], atol=1e-6)
        np.testing.assert_array_equal(scripted[1], plain[1])
    assert runner.graphs.traces == 4   # (backbone, neck + head) for batch 1, again for batch 3
    monkeypatch.setattr(graphs, 'MAX_GRAPHS', 3)
    runner.predict(samples[:2])
    assert runner.graphs.traces == 6 and len(runner.graphs.graphs) == 3


def test_torchscript_is_off_under_bf16_and_int8(network):
    model, _ = network
    assert TorchRunner(model, FastPathOptions(bf16=True)).graphs is None
    assert TorchRunner(model, FastPathOptions(int8=True)).graphs is None


def test_prepare_builds_the_batch_1_graphs_so_tracking_builds_none(network):
    model, processor = network
    runner = TorchRunner(model, FastPathOptions())
    runner.graphs.prepare((1,))
    built = runner.graphs.traces
    assert built == 3   # backbone on 2 maps and on 1, neck + head on 1 pair
    tracker = OnlineTracker(model, processor, runner=runner)
    tracker.init(car_scan(CENTRE), car_box(CENTRE))
    for step in range(3):
        tracker.track(car_scan(CENTRE + [0.1 * step, 0, 0]))
    assert runner.graphs.traces == built


def test_predict_walks_the_modules_only_to_leave_training_mode(network, monkeypatch):
    model, processor = network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 2)
    runner = TorchRunner(model, FastPathOptions(dense_engine='eager'))
    walks = []
    real_train = type(model).train
    monkeypatch.setattr(type(model), 'train', lambda self, mode=True: walks.append(mode) or real_train(self, mode))
    first = runner.predict(samples)
    assert walks == []   # already in eval mode: no walk over the modules per call
    model.train()
    again = runner.predict(samples)
    assert walks == [True, False] and not any(m.training for m in model.modules())
    np.testing.assert_array_equal(first[0], again[0])


def test_track_batch_checks_a_scan_shared_by_many_trackers_once(monkeypatch):
    processor = toy_processor()
    from pcdet_sot.tracking import online_tracker

    checked = []
    real = online_tracker.clean_points
    monkeypatch.setattr(online_tracker, 'clean_points', lambda p, n: checked.append(id(p)) or real(p, n))
    starts = [np.array([0.0, 0.0, -0.8]), np.array([30.0, -4.0, -0.8]), np.array([-8.0, 12.0, -0.8])]
    scan = np.concatenate([car_scan(s, seed=i) for i, s in enumerate(starts)]).astype(np.float32)
    other = car_scan(starts[0], seed=7).astype(np.float32)
    net = CentroidNet()
    trackers = [OnlineTracker(net, processor) for _ in range(4)]
    for t, s in zip(trackers, starts + starts[:1]):
        t.init(scan, car_box(s))
    checked.clear()
    track_batch(trackers, [scan, scan, scan, other])
    assert sorted(checked) == sorted([id(scan), id(other)])
