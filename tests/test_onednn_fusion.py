"""oneDNN Graph fusion of the TorchScript dense graphs (every CPU runner, ``TorchRunner.fuses``,
pcdet_sot/inference/graphs.py): which graphs are fused, that they run fused on the inputs the
tracker hands them, that they equal the unfused graphs, and that the global switch is put back."""
import pytest
import torch

from pcdet_sot.inference import graphs as graphs_module
from pcdet_sot.inference.graphs import FUSION_MIN_BATCH, DenseGraphs
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner

pytestmark = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason='this torch build has no oneDNN')
FUSION_GROUP = 'prim::oneDNNFusionGroup'


def scatter_maps(model, num, seed=0):
    """(num, C, ny, nx) maps in the scatter's layout (a channels-last view of its canvas)."""
    scatter = model.map_to_bev
    canvas = torch.rand(num, scatter.ny, scatter.nx, scatter.num_bev_features, generator=torch.Generator().manual_seed(seed))
    return canvas.permute(0, 3, 1, 2)


def last_run_fused():
    return FUSION_GROUP in str(torch.jit.last_executed_optimized_graph())


def run_backbone(graphs, model, maps):
    return graphs.backbone(model.backbone_2d, {'spatial_features': maps})['multi_scale_features']


def run_pair(graphs, feats, num):
    out = graphs.pair({'template': {'multi_scale_features': [f[:num] for f in feats]},
                       'search': {'multi_scale_features': [f[num:] for f in feats]},
                       'template_size': torch.ones(num, 3)})
    return out['head_outputs'], out['pred_boxes']


@pytest.mark.parametrize('pairs', [FUSION_MIN_BATCH['neck_head'], 8])
def test_fused_graphs_run_fused_and_equal_the_unfused_ones(small_car_network, pairs):
    model, _ = small_car_network
    fused, plain = DenseGraphs(model, 'cpu', fusion=True), DenseGraphs(model, 'cpu', fusion=False)
    maps = scatter_maps(model, 2 * pairs)
    with torch.inference_mode():
        feats = {g: run_backbone(g, model, maps) for g in (plain, fused)}
        for _ in range(2):   # after the build: the fused plan, not the unfused fallback
            run_backbone(fused, model, scatter_maps(model, 2 * pairs, seed=1))
            assert last_run_fused()
        heads = {g: run_pair(g, feats[plain], pairs) for g in (plain, fused)}
        run_pair(fused, feats[plain], pairs)
        assert last_run_fused()
        run_pair(plain, feats[plain], pairs)
        assert not last_run_fused()
    for got, want in zip(feats[fused], feats[plain]):
        torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
    (out, boxes), (ref, ref_boxes) = heads[fused], heads[plain]
    for key in ('enc_coords', 'enc_logits', 'dec_coords', 'dec_logits'):
        torch.testing.assert_close(out[key], ref[key], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(boxes, ref_boxes, atol=1e-4, rtol=1e-4)


def test_the_smallest_batches_stay_unfused(small_car_network):
    model, _ = small_car_network
    graphs = DenseGraphs(model, 'cpu', fusion=True)
    assert not graphs.fuses('backbone', torch.zeros(1, 1)) and graphs.fuses('backbone', torch.zeros(2, 1))
    pairs = 3   # the neck and head of 1-3 pairs measured faster unfused (docs/benchmarks.md)
    with torch.inference_mode():
        feats = run_backbone(graphs, model, scatter_maps(model, 2 * pairs))
        run_backbone(graphs, model, scatter_maps(model, 1))
        run_backbone(graphs, model, scatter_maps(model, 1))
        assert not last_run_fused()   # one map: torch 2.13's fused backbone corrupted the heap
        for _ in range(2):
            run_pair(graphs, feats, pairs)
        assert not last_run_fused()


@pytest.mark.parametrize('before', [False, True])
def test_the_global_fusion_switch_is_put_back(small_car_network, before):
    model, _ = small_car_network
    torch.jit.enable_onednn_fusion(before)
    try:
        with torch.inference_mode():
            run_backbone(DenseGraphs(model, 'cpu', fusion=True), model, scatter_maps(model, 2))
            run_backbone(DenseGraphs(model, 'cpu', fusion=False), model, scatter_maps(model, 2))
        assert torch.jit.onednn_fusion_enabled() is before
    finally:
        torch.jit.enable_onednn_fusion(False)


def test_a_graph_that_does_not_fuse_raises(small_car_network, monkeypatch):
    model, _ = small_car_network
    monkeypatch.setattr(graphs_module.torch.jit, 'enable_onednn_fusion', lambda enabled: None)   # nothing fuses
    with pytest.raises(RuntimeError, match='DENSE_ENGINE onnxruntime or eager'), torch.inference_mode():
        run_backbone(DenseGraphs(model, 'cpu', fusion=True), model, scatter_maps(model, 2))


def test_every_cpu_runner_fuses_and_the_attribute_reaches_the_graphs(small_car_network):
    model, _ = small_car_network
    assert TorchRunner(model).graphs.fusion and TorchRunner(model, FastPathOptions(dense_engine='mixed')).graphs.fusion
    unfused = type('Unfused', (TorchRunner,), {'fuses': False})   # bench_speed's unfused path
    assert not unfused(model).graphs.fusion and not unfused(model)._vfe_step.keywords['fused_product']
    assert not DenseGraphs(model, 'meta', fusion=True).fusion   # CPU only
