"""The cheaper forms of the inference fast path (issue 18): stacked branches, the VFE on the
valid points, the spatial reduction as one matrix product, denormals flushed."""
import numpy as np
import pytest
import torch
import torch.nn as nn
from easydict import EasyDict

from pcdet_sot.inference.parity import jittered_samples
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner, sparse_vfe_forward, stack_branch_dicts
from pcdet_sot.models.model_utils.conv_tokens import patch_conv
from pcdet_sot.models.model_utils.dummy_inputs import random_branch
from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

from stand_in_net import CentroidNet, car_box, car_scan, toy_processor

CENTRE = np.array([12.0, 3.0, -0.8])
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


@pytest.mark.parametrize('ch, out, k, side', [(32, 32, 8, 8), (16, 24, 2, 6), (8, 8, 4, 8), (12, 20, 1, 5)])
@pytest.mark.parametrize('channels_last', [False, True])
def test_patch_conv_is_the_strided_conv(ch, out, k, side, channels_last):
    torch.manual_seed(0)
    conv = nn.Conv2d(ch, out, k, k)
    fmap = torch.randn(3, ch, side, side)
    if channels_last:   # the layout of tokens seen as a map
        fmap = fmap.contiguous(memory_format=torch.channels_last)
    expected = conv(fmap).flatten(2).transpose(1, 2)
    torch.testing.assert_close(patch_conv(fmap, conv), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize('conv', [nn.Conv2d(4, 4, 3, 1, padding=1), nn.Conv2d(4, 4, 2, 1), nn.Conv2d(4, 4, (1, 2), (1, 2)),
                                  nn.Conv2d(4, 4, 1, groups=2)])
def test_patch_conv_refuses_a_conv_whose_kernel_does_not_tile_the_map(conv):
    with pytest.raises(ValueError, match='square kernel = stride'):
        patch_conv(torch.zeros(1, 4, 4, 4), conv)


def test_the_graphs_hold_the_conv_weights_channels_last_and_copy_none_per_call(small_car_network):
    from pcdet_sot.inference.graphs import DenseGraphs, channels_last_convs

    model, _ = small_car_network
    backbone = model.backbone_2d
    convs = [m for m in backbone.modules() if isinstance(m, nn.Conv2d)]
    copy = channels_last_convs(backbone)
    copied = [m for m in copy.modules() if isinstance(m, nn.Conv2d)]
    assert all(c.weight.is_contiguous(memory_format=torch.channels_last) and torch.equal(c.weight, m.weight)
               for c, m in zip(copied, convs))
    assert all(m.weight.is_contiguous() for m in convs)   # the model's own weights as they were
    norm, norm_copy = backbone.norms[0], copy.norms[0]
    assert norm_copy is not norm and norm_copy.weight is norm.weight   # every other tensor shared
    # the scatter's maps are channels-last: a graph with weights in the other layout copied each one per call
    x = torch.randn(2, model.map_to_bev.num_bev_features, model.map_to_bev.ny, model.map_to_bev.nx)
    x = x.contiguous(memory_format=torch.channels_last)
    graphs = DenseGraphs(model, 'cpu')
    with torch.inference_mode():
        feats = graphs.backbone(backbone, {'spatial_features': x})['multi_scale_features']
        expected = backbone({'spatial_features': x})['multi_scale_features']
        with torch.profiler.profile(record_shapes=True) as prof:
            graphs.backbone(backbone, {'spatial_features': x})
    for got, want in zip(feats, expected):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    weight_shapes = [list(m.weight.shape) for m in convs if m.groups == 1]
    copies = [e for e in prof.events() if e.name == 'aten::copy_' and e.input_shapes and e.input_shapes[0] in weight_shapes]
    assert not copies, copies


def test_stack_branch_dicts_numbers_the_samples_on():
    a = dict(voxels=torch.zeros(2, 4, 4), voxel_num_points=torch.tensor([1, 2]),
             voxel_coords=torch.tensor([[0, 0, 1, 1], [1, 0, 2, 2]]), batch_size=2)
    b = dict(voxels=torch.ones(1, 4, 4), voxel_num_points=torch.tensor([3]),
             voxel_coords=torch.tensor([[0, 0, 5, 5]]), batch_size=1)
    out = stack_branch_dicts([a, b])
    assert out['batch_size'] == 3
    assert out['voxel_coords'][:, 0].tolist() == [0, 1, 2]
    assert out['voxel_coords'][2, 2:].tolist() == [5, 5] and out['voxel_num_points'].tolist() == [1, 2, 3]


@pytest.mark.parametrize('num', [1, 3])
def test_stacked_branches_give_the_unstacked_boxes_in_one_backbone_call(small_car_network, num):
    model, processor = small_car_network
    scan, box = car_scan(CENTRE), car_box(CENTRE)
    calls = []
    hook = model.backbone_2d.register_forward_hook(lambda m, i, o: calls.append(o['spatial_features'].shape[0]))
    results = {}
    try:
        for stack in (True, False):
            # one network call per step (BATCH_THREADS 1), whose backbone calls are counted
            runner = TorchRunner(model, FastPathOptions(stack_branches=stack, cache_template=False, dense_engine='eager',
                                                        batch_threads=1))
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


def test_stacked_and_per_branch_network_outputs_agree(small_car_network):
    model, processor = small_car_network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 4)
    stacked = TorchRunner(model, FastPathOptions()).predict(samples)
    plain = TorchRunner(model, FastPathOptions(stack_branches=False)).predict(samples)
    np.testing.assert_allclose(stacked[0], plain[0], atol=1e-4)
    np.testing.assert_allclose(stacked[2], plain[2], atol=1e-5)


def test_a_cpu_runner_flushes_denormals_the_reference_path_too(small_car_network):
    model, _ = small_car_network
    try:
        torch.set_flush_denormal(False)
        tiny = torch.tensor([1e-39], dtype=torch.float32)   # below float32's smallest normal (1.2e-38)
        assert (tiny * 1.0).item() != 0.0
        TorchRunner(model, FastPathOptions.reference())
        assert (tiny * 1.0).item() == 0.0
    finally:
        torch.set_flush_denormal(False)


def test_torchscript_graphs_agree_with_the_eager_modules_and_are_traced_once_per_shape(small_car_network, monkeypatch):
    from pcdet_sot.inference import graphs

    model, processor = small_car_network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 3)
    runner = TorchRunner(model, FastPathOptions(batch_threads=1))   # one graph per batch size, not per chunk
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


def test_torchscript_is_off_under_bf16_and_int8(small_car_network, native_bf16):
    model, _ = small_car_network
    assert TorchRunner(model, FastPathOptions(precision='bf16')).graphs is None
    assert TorchRunner(model, FastPathOptions(precision='int8')).graphs is None


def test_prepare_builds_the_batch_1_graphs_so_tracking_builds_none(small_car_network):
    model, processor = small_car_network
    runner = TorchRunner(model, FastPathOptions())
    runner.graphs.prepare((1,))
    built = runner.graphs.traces
    assert built == 3   # backbone on 2 maps and on 1, neck + head on 1 pair
    tracker = OnlineTracker(model, processor, runner=runner)
    tracker.init(car_scan(CENTRE), car_box(CENTRE))
    for step in range(3):
        tracker.track(car_scan(CENTRE + [0.1 * step, 0, 0]))
    assert runner.graphs.traces == built


def test_predict_walks_the_modules_only_to_leave_training_mode(small_car_network, monkeypatch):
    model, processor = small_car_network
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


@pytest.mark.parametrize('cls, extra', [(PillarVFE, {}), (PillarVFE, {'USE_ABSLOTE_XYZ': False}), (PyramidPillarVFE, {}),
                                        (PyramidPillarVFE, {'BITS': 2}), (PillarVFE, {'WITH_DISTANCE': True}),
                                        (PyramidPillarVFE, {'WITH_DISTANCE': True})])
def test_the_numba_point_features_are_the_tensor_rows(cls, extra):
    from pcdet_sot.inference.point_features import kernel_applies, valid_point_features

    vfe = cls(EasyDict(NUM_FILTERS=[32], **extra), 4, INFO['voxel_size'], INFO['point_cloud_range'])
    branch = random_branch(INFO, [150, 40], 16, np.random.default_rng(3))
    branch['voxel_num_points'][:5] = 0
    branch['voxel_num_points'][5] = 16   # a full pillar
    branch['voxel_num_points'][6] = 20   # a count over the 16 slots: the mean divides by the count, as the tensor form
    expected, expected_index = vfe.valid_point_features(branch)
    rows, pillar_index = valid_point_features(vfe, branch)
    assert kernel_applies(vfe) and rows.dtype == torch.float32
    np.testing.assert_array_equal(pillar_index.numpy(), expected_index.numpy())
    if vfe.with_distance:   # the distance column may differ in its last bit (sqrt of a sum of squares)
        torch.testing.assert_close(rows, expected, atol=1e-6, rtol=1e-6)
    else:
        assert torch.equal(rows, expected)


def test_the_numba_point_features_apply_only_to_the_feature_code_they_reproduce():
    from pcdet_sot.inference.point_features import kernel_applies, valid_point_features

    class OwnEncoding(PyramidPillarVFE):   # its encode is applied to the kernel's rows
        def encode(self, features):
            return super().encode(features) * 2

    class OwnInputs(PillarVFE):
        def _branch_inputs(self, batch_dict):
            return super()._branch_inputs(batch_dict)

    args = (4, INFO['voxel_size'], INFO['point_cloud_range'])
    branch = random_branch(INFO, [20], 16, np.random.default_rng(0))
    own = OwnEncoding(EasyDict(NUM_FILTERS=[32]), *args)
    assert kernel_applies(own) and torch.equal(valid_point_features(own, branch)[0], own.valid_point_features(branch)[0])
    assert not kernel_applies(OwnInputs(EasyDict(NUM_FILTERS=[32]), *args))
    with pytest.raises(TypeError, match='OwnInputs has its own point features'):
        valid_point_features(OwnInputs(EasyDict(NUM_FILTERS=[32]), *args), branch)
    vfe = PillarVFE(EasyDict(NUM_FILTERS=[32]), *args)
    branch['voxels'] = branch['voxels'][..., :3]
    with pytest.raises(ValueError, match=r'voxels must be \(M, P, 4\)'):
        valid_point_features(vfe, branch)


def test_the_numba_pillar_max_is_the_scatter_max():
    from pcdet_sot.inference.point_features import pillar_max

    rng = np.random.default_rng(1)
    values = torch.from_numpy(rng.normal(size=(300, 8)).astype(np.float32))
    pillar_index = torch.from_numpy(np.sort(rng.integers(0, 60, 300)))
    pillar_index[pillar_index == 7] = 8   # pillar 7 has no row: 0
    expected = values.new_full((64, 8), float('-inf')).scatter_reduce_(
        0, pillar_index[:, None].expand_as(values), values, 'amax')
    expected = torch.where(torch.isfinite(expected), expected, torch.zeros_like(expected))
    out = pillar_max(values, pillar_index, 64)
    assert torch.equal(out, expected) and out[7].eq(0).all() and out[60:].eq(0).all()
    assert (out[8] != 0).all()


def test_the_runner_uses_the_numba_point_features_on_the_cpu(small_car_network, monkeypatch):
    from pcdet_sot.inference import point_features

    model, processor = small_car_network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 2)
    calls = []
    real = point_features._fill_rows
    monkeypatch.setattr(point_features, '_fill_rows', lambda *a: calls.append(1) or real(*a))
    runner = TorchRunner(model, FastPathOptions(dense_engine='eager', batch_threads=1))   # one call: one pass
    tensor_rows = TorchRunner(model, FastPathOptions(dense_engine='eager', batch_threads=1))
    tensor_rows._vfe_step = sparse_vfe_forward   # the tensor rows of vfe.valid_point_features
    assert runner.uses_point_kernel
    fast = runner.predict(samples)
    assert calls == [1]   # template and search stacked: one pass
    plain = tensor_rows.predict(samples)
    assert calls == [1]
    np.testing.assert_allclose(fast[0], plain[0], atol=1e-5)
    assert not TorchRunner(model, FastPathOptions(sparse_vfe=False)).uses_point_kernel
