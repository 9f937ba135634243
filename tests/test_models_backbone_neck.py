"""Attention head merging, the PVTv2 backbone and the CrossFPN neck."""
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.backbones_2d import PVTv2Siamese
from pcdet_sot.models.model_utils.transformer import DropPath, grid_sine_embedding, multi_head_attention
from pcdet_sot.models.necks import CrossFPN


def test_heads_are_merged_head_major_per_token():
    torch.manual_seed(0)
    bsz, n_q, n_k, heads, d = 2, 5, 7, 4, 3
    q, k, v = torch.randn(bsz, n_q, heads * d), torch.randn(bsz, n_k, heads * d), torch.randn(bsz, n_k, heads * d)
    out = multi_head_attention(q, k, v, heads)
    # reference: each head attends on its own channel slice; outputs concatenated per token
    for h in range(heads):
        sl = slice(h * d, (h + 1) * d)
        w = torch.softmax(q[..., sl] @ k[..., sl].transpose(1, 2) / d ** 0.5, dim=-1)
        torch.testing.assert_close(out[..., sl], w @ v[..., sl], rtol=1e-5, atol=1e-5)
    # and it agrees with torch's own multi-head attention given identity projections
    mha = torch.nn.MultiheadAttention(heads * d, heads, bias=False, batch_first=True)
    with torch.no_grad():
        mha.in_proj_weight.copy_(torch.eye(heads * d).repeat(3, 1))
        mha.out_proj.weight.copy_(torch.eye(heads * d))
    torch.testing.assert_close(out, mha(q, k, v, need_weights=False)[0], rtol=1e-5, atol=1e-5)



def test_one_key_gives_its_value_to_every_query_without_the_kernel(monkeypatch):
    from pcdet_sot.models.model_utils import transformer

    calls = []
    kernel = transformer.F.scaled_dot_product_attention
    monkeypatch.setattr(transformer.F, 'scaled_dot_product_attention', lambda *a, **kw: calls.append(1) or kernel(*a, **kw))
    torch.manual_seed(0)
    q, k, v = torch.randn(2, 5, 12), torch.randn(2, 1, 12), torch.randn(2, 1, 8)
    reference = kernel(q.reshape(2, 5, 4, 3).transpose(1, 2), k.reshape(2, 1, 4, 3).transpose(1, 2),
                       v.reshape(2, 1, 4, 2).transpose(1, 2)).transpose(1, 2).reshape(2, 5, 8)
    with torch.no_grad():
        out = multi_head_attention(q, k, v, 4)
    assert calls == [] and torch.equal(out, reference) and torch.equal(out, v.expand(2, 5, 8))
    # where q and k need gradients the kernel runs, so they get (zero) gradients rather than none
    q.requires_grad_(True)
    k.requires_grad_(True)
    out = multi_head_attention(q, k, v, 4)
    assert calls == [1]
    grad_q, grad_k = torch.autograd.grad(out.sum(), (q, k))
    assert torch.count_nonzero(grad_q) == 0 and torch.count_nonzero(grad_k) == 0
    with torch.no_grad():
        multi_head_attention(q, k, v, 4, dropout_p=0.5)
    assert calls == [1, 1]   # attention dropout drops the one weight at times: the kernel, not the shortcut

def pvt_cfg(**kw):
    cfg = dict(NAME='PVTv2Siamese', DEPTHS=[2, 1, 1, 1], EMBED_DIMS=[16, 32, 40, 64], NUM_HEADS=[1, 2, 5, 8],
               MLP_RATIOS=[2, 2, 2, 2], SR_RATIOS=[8, 4, 2, 1], DROP_PATH_RATE=0.1)
    cfg.update(kw)
    return EasyDict(cfg)


@pytest.mark.parametrize('size', [64, 85])
def test_pvt_scales_and_strides(size):
    net = PVTv2Siamese(pvt_cfg(), input_channels=8)
    feats = net({'spatial_features': torch.randn(2, 8, size, size)})['multi_scale_features']
    expect = [size]
    for _ in range(4):
        expect.append((expect[-1] - 1) // (4 if len(expect) == 1 else 2) + 1)
    assert [tuple(f.shape) for f in feats] == [(2, c, s, s) for c, s in zip([16, 32, 40, 64], expect[1:])]
    assert net.feature_strides == [4, 8, 16, 32] and net.num_channels_per_level == [16, 32, 40, 64]
    # patch embeds: stage 1 conv k7 s4 p3, later k3 s2 p1
    convs = [pe.proj for pe in net.patch_embeds]
    assert [(c.kernel_size[0], c.stride[0], c.padding[0]) for c in convs] == [(7, 4, 3)] + [(3, 2, 1)] * 3
    # sr convs use kernel = stride = sr ratio; drop path grows 0 -> 0.1 over the 5 blocks
    assert net.stages[0][0].attn.sr.kernel_size == (8, 8) and not hasattr(net.stages[3][0].attn, 'sr')
    rates = [blk.drop_path.p for stage in net.stages for blk in stage]
    assert rates[0] == 0.0 and rates[-1] == pytest.approx(0.1) and rates == sorted(rates)
    assert net.stages[0][0].mlp.dwconv.groups == 32


def test_pvt_config_errors():
    with pytest.raises(ValueError, match='one per stage'):
        PVTv2Siamese(pvt_cfg(SR_RATIOS=[8, 4, 2]), input_channels=8)
    with pytest.raises(ValueError, match='NUM_HEADS'):
        PVTv2Siamese(pvt_cfg(EMBED_DIMS=[16, 32, 42, 64]), input_channels=8)
    cfg = pvt_cfg()
    del cfg['MLP_RATIOS']
    with pytest.raises(ValueError, match='MLP_RATIOS'):
        PVTv2Siamese(cfg, input_channels=8)


def test_drop_path_train_and_eval():
    dp = DropPath(0.5)
    x = torch.ones(1000, 3)
    dp.train()
    y = dp(x)
    kept = (y[:, 0] > 0).float().mean().item()
    assert 0.4 < kept < 0.6 and torch.all((y == 0) | (y == 2))
    dp.eval()
    assert torch.equal(dp(x), x)


def neck_inputs(bsz=2, sizes=(16, 8, 4, 2), chans=(16, 32, 40, 64), seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(bsz, c, s, s, generator=g) for c, s in zip(chans, sizes)]


def test_cross_fpn_shapes_and_dependence_on_template():
    neck = CrossFPN(EasyDict(NAME='CrossFPN', NUM_CHANNELS=32, NUM_HEADS=8, FFN_DIM=64), [16, 32, 40, 64]).eval()
    search, template = neck_inputs(seed=0), neck_inputs(seed=1)
    out = neck({'template': {'multi_scale_features': template}, 'search': {'multi_scale_features': search}})
    fused = out['fused_features']
    assert [tuple(f.shape) for f in fused] == [(2, 32, s, s) for s in (16, 8, 4, 2)]
    other = neck({'template': {'multi_scale_features': neck_inputs(seed=2)},
                  'search': {'multi_scale_features': search}})['fused_features']
    assert not torch.allclose(fused[0], other[0]), 'fused features must depend on the template'
    # the top-down path carries level 4 into level 1: perturbing the coarsest search map moves level 1
    search2 = [f.clone() for f in search]
    search2[3] += 1.0
    moved = neck({'template': {'multi_scale_features': template},
                  'search': {'multi_scale_features': search2}})['fused_features']
    assert not torch.allclose(moved[0], fused[0])
    assert not torch.allclose(moved[3], fused[3])
    assert len(neck.lateral_convs) == 4 and all(c.kernel_size == (1, 1) for c in neck.lateral_convs)
    assert all(c.kernel_size == (3, 3) for c in neck.output_convs)


def test_cross_fpn_odd_sizes():
    neck = CrossFPN(EasyDict(NAME='CrossFPN', NUM_CHANNELS=16, NUM_HEADS=4, FFN_DIM=32), [8, 8, 8, 8])
    feats = neck_inputs(1, sizes=(22, 11, 6, 3), chans=(8, 8, 8, 8))
    fused = neck({'template': {'multi_scale_features': feats}, 'search': {'multi_scale_features': feats}})
    assert [f.shape[-1] for f in fused['fused_features']] == [22, 11, 6, 3]
    with pytest.raises(ValueError, match='4 levels'):
        neck({'template': {'multi_scale_features': feats[:3]}, 'search': {'multi_scale_features': feats}})


def test_cross_fpn_search_queries_template_keys():
    """Template and search maps of different sizes: every level is a cross-attention with the
    search cells as queries and the template cells as keys / values (each with its own
    position embedding), then the top-down sum and the 3x3 convs, on the search grid."""
    neck = CrossFPN(EasyDict(NAME='CrossFPN', NUM_CHANNELS=32, NUM_HEADS=4, FFN_DIM=64), [16, 32, 40, 64]).eval()
    g = torch.Generator().manual_seed(0)
    # wider than high (rows != columns), so a swapped height / width shows
    search = [torch.randn(2, c, h, w, generator=g) for c, (h, w) in zip((16, 32, 40, 64), ((12, 16), (6, 8), (3, 4), (2, 2)))]
    template = [torch.randn(2, c, h, w, generator=g) for c, (h, w) in zip((16, 32, 40, 64), ((6, 4), (3, 2), (2, 1), (1, 1)))]
    with torch.no_grad():
        out = neck({'template': {'multi_scale_features': template},
                    'search': {'multi_scale_features': search}})['fused_features']
        levels = []
        for lateral, block, t_map, s_map in zip(neck.lateral_convs, neck.cross_blocks, template, search):
            t_map, s_map = lateral(t_map), lateral(s_map)
            tokens = block(s_map.flatten(2).transpose(1, 2), t_map.flatten(2).transpose(1, 2),
                           grid_sine_embedding(*s_map.shape[2:], 32)[None],
                           grid_sine_embedding(*t_map.shape[2:], 32)[None])
            levels.append(tokens.transpose(1, 2).reshape(s_map.shape))
        for i in (2, 1, 0):
            levels[i] = levels[i] + torch.nn.functional.interpolate(levels[i + 1], size=levels[i].shape[-2:])
        expect = [conv(f) for conv, f in zip(neck.output_convs, levels)]
    assert [tuple(f.shape) for f in out] == [(2, 32, 12, 16), (2, 32, 6, 8), (2, 32, 3, 4), (2, 32, 2, 2)]
    for got, want in zip(out, expect):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_cross_fpn_template_is_a_set_of_keys_without_position_embedding():
    """Without the position embedding the template cells are an unordered set of keys: a
    mirrored template gives the same features, a mirrored search map other ones; with the
    embedding the template's layout counts."""
    cfg = EasyDict(NAME='CrossFPN', NUM_CHANNELS=32, NUM_HEADS=4, FFN_DIM=64, USE_POS_EMBED=False)
    search, template = neck_inputs(sizes=(16, 8, 4, 2), seed=0), neck_inputs(sizes=(6, 3, 2, 1), seed=1)

    def fused(neck, t_feats, s_feats):
        with torch.no_grad():
            return neck({'template': {'multi_scale_features': t_feats},
                         'search': {'multi_scale_features': s_feats}})['fused_features']

    def mirror(feats):
        return [f.flip(-1) for f in feats]

    plain = CrossFPN(cfg, [16, 32, 40, 64]).eval()
    base = fused(plain, template, search)
    for a, b in zip(base, fused(plain, mirror(template), search)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(base[0], fused(plain, template, mirror(search))[0], atol=1e-3)
    embedded = CrossFPN(EasyDict(cfg, USE_POS_EMBED=True), [16, 32, 40, 64]).eval()
    embedded.load_state_dict(plain.state_dict())
    assert not torch.allclose(fused(embedded, template, search)[0], fused(embedded, mirror(template), search)[0],
                              atol=1e-4)


def test_cross_fpn_defaults():
    """The documented defaults: 256 channels, 8 heads, FFN 256, no dropout, position embedding on."""
    neck = CrossFPN(EasyDict(NAME='CrossFPN'), [8, 8, 8, 8])
    block = neck.cross_blocks[0]
    assert neck.num_channels == 256 and neck.lateral_convs[0].out_channels == 256
    assert block.attn.num_heads == 8 and block.ffn.net[0].out_features == 256
    assert block.drop.p == 0.0 and neck.use_pos_embed is True


def test_grid_embedding_is_made_once_per_shape_and_serves_training_after_inference():
    from pcdet_sot.models.model_utils import transformer

    with torch.inference_mode():   # first made while tracking
        first = grid_sine_embedding(3, 5, 16)
    assert grid_sine_embedding(3, 5, 16) is first and grid_sine_embedding(5, 3, 16) is not first
    torch.testing.assert_close(first, transformer._grid_embedding(3, 5, 16, torch.device('cpu'), torch.float32),
                               rtol=0, atol=0)
    assert first.shape == (15, 16) and not first.is_inference() and not first.requires_grad
    # then in training: an op that saves it for backward (an inference tensor could not be saved)
    x = torch.randn(15, 16, requires_grad=True)
    (x * first).sum().backward()
    torch.testing.assert_close(x.grad, first)
    with pytest.raises(ValueError, match='divisible by 4'):
        grid_sine_embedding(3, 5, 18)
