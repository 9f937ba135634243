"""The training step's speed-ups give the old forms' values (fused AdamW, the depthwise conv on a 1 x 1
map, the valid-points PFN), and bench_train's profile attributes a step to its modules."""
import copy
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.datasets.processor import data_info_from_config
from pcdet_sot.models import build_network
from pcdet_sot.models.backbones_2d.pvt_v2 import depthwise_on_one_cell
from pcdet_sot.models.model_utils.dummy_inputs import random_branch, random_pair_batch
from pcdet_sot.models.vfe.pillar_vfe import PillarVFE
from pcdet_sot.train_utils import build_optimizer
from pcdet_sot.train_utils.optimization import fused_ok
from tool_utils import load_tool

train_profile = load_tool('bench/train_profile')
SMALL_CFG = 'cfgs/synthetic_models/pillartrack_small_car.yaml'


def _small_model(seed=0):
    cfg = cfg_from_yaml_file(SMALL_CFG)
    torch.manual_seed(seed)
    info = data_info_from_config(cfg.DATA_CONFIG)
    return cfg, build_network(cfg.MODEL, info).train(), info


def _grads(model):
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


def test_adam_is_fused_on_cpu_and_close_to_the_loop():
    cfg, model, _ = _small_model()
    fused = build_optimizer(model, EasyDict(OPTIMIZER='adamw', LR=1e-3, WEIGHT_DECAY=0.05))
    assert fused.param_groups[0]['fused'] is True
    twin = copy.deepcopy(model)
    loop = torch.optim.AdamW(twin.parameters(), lr=1e-3, weight_decay=0.05, foreach=False)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        for a, b in zip(model.parameters(), twin.parameters()):
            a.grad = torch.randn(a.shape, generator=gen)
            b.grad = a.grad.clone()
        fused.step()
        loop.step()
    for a, b in zip(model.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert not fused_ok([]) and not fused_ok([torch.zeros(2, dtype=torch.long)])
    sgd = build_optimizer(model, EasyDict(OPTIMIZER='sgd', LR=1e-3))
    assert not sgd.param_groups[0].get('fused')


def test_one_cell_depthwise_equals_the_conv_with_its_gradients():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(16, 16, 3, 1, 1, groups=16)
    tokens = torch.randn(4, 1, 16, requires_grad=True)
    ref = conv(tokens.transpose(1, 2).reshape(4, 16, 1, 1)).flatten(2).transpose(1, 2)
    weight = torch.randn_like(ref)
    (ref * weight).sum().backward()
    ref_grads = [t.grad.clone() for t in (tokens, conv.weight, conv.bias)]
    for t in (tokens, conv.weight, conv.bias):
        t.grad = None
    out = depthwise_on_one_cell(tokens, conv)
    (out * weight).sum().backward()
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
    for got, want in zip((tokens.grad, conv.weight.grad, conv.bias.grad), ref_grads):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    assert conv.weight.grad[:, 0, 0, 0].abs().max() == 0   # the taps on padding get zero, as the conv's


@pytest.mark.parametrize('filters', [[32], [16, 32]])
def test_valid_points_pfn_equals_the_dense_slots(filters):
    _, _, info = _small_model()
    cfg = EasyDict(NAME='PillarVFE', NUM_FILTERS=filters)
    torch.manual_seed(0)
    vfe = PillarVFE(cfg, info['num_point_features'], info['voxel_size'], info['point_cloud_range']).train()
    twin = copy.deepcopy(vfe)
    branch = random_branch(info, [40, 0, 25], 8, np.random.default_rng(0))   # an empty sample
    out = vfe(dict(branch))['pillar_features']
    with train_profile.old_forms({'sparse_vfe'}):
        ref = twin(dict(branch))['pillar_features']
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    weight = torch.randn_like(ref)
    (out * weight).sum().backward()
    (ref * weight).sum().backward()
    for (name, a), b in zip(vfe.named_parameters(), twin.parameters()):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-5, msg=name)
    torch.testing.assert_close(vfe.pfn_layers[0].norm.running_mean, twin.pfn_layers[0].norm.running_mean)
    vfe.eval()
    with torch.no_grad():   # inference keeps the dense slots: bitwise the old form
        now = vfe(dict(branch))['pillar_features']
        with train_profile.old_forms({'sparse_vfe'}):
            assert torch.equal(now, vfe(dict(branch))['pillar_features'])


def test_training_step_equals_the_old_forms():
    cfg, model, info = _small_model()
    twin = copy.deepcopy(model)
    batch = random_pair_batch(info, batch_size=2, num_pillars=40, seed=1)
    new_opt = train_profile.optimizer_for(model, cfg.OPTIMIZATION, set())
    old_opt = train_profile.optimizer_for(twin, cfg.OPTIMIZATION, set(train_profile.SPEEDUPS))
    losses = []
    for net, opt, old in ((model, new_opt, set()), (twin, old_opt, set(train_profile.SPEEDUPS))):
        torch.manual_seed(3)
        with train_profile.old_forms(old):
            loss = net(copy.deepcopy(batch))[0]
            loss.backward()
        losses.append(loss.detach())
    torch.testing.assert_close(losses[0], losses[1], rtol=1e-5, atol=1e-6)
    new_grads, old_grads = _grads(model), _grads(twin)
    assert new_grads.keys() == old_grads.keys()
    for name in new_grads:
        torch.testing.assert_close(new_grads[name], old_grads[name], rtol=1e-3, atol=1e-5, msg=name)
    new_opt.step()
    old_opt.step()
    for a, b in zip(model.parameters(), twin.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_profile_gives_each_module_its_forward_and_backward():
    cfg, model, info = _small_model()
    optimizer = build_optimizer(model, cfg.OPTIMIZATION)
    batches = [random_pair_batch(info, batch_size=2, num_pillars=30, seed=s) for s in range(3)]
    attr, averages, wall = train_profile.profile_steps(model, optimizer, batches, warmup=1)
    for scope in train_profile.MODULES + ('head',):
        assert attr[(scope, 'forward')] > 0 and attr[(scope, 'backward')] > 0, scope
    assert attr[("optimizer", "forward")] > 0 and attr[('loss', 'forward')] > 0 and wall > 0
    assert 'forward' not in model.vfe.__dict__ and 'network' not in model.head.__dict__   # hooks removed
    parts = dict.fromkeys(train_profile.DATA_PARTS + ('other',), 0.001)
    rows, total = train_profile.profile_rows(attr, 2, parts)
    assert abs(sum(r[4] for r in rows) - 1) < 1e-9 and total > 0
    assert len(train_profile.render_rows(rows)) == len(rows) and train_profile.top_ops(averages, 2, 3)


class _StubPipeline:
    """A dataset with the parts timed_pipeline wraps, each taking a known time."""

    def __init__(self):
        self.frame_dataset = SimpleNamespace(get_points=lambda: time.sleep(0.002))
        self.processor = SimpleNamespace(crop_template=lambda: time.sleep(0.003), crop_search=lambda: None,
                                         pillarizer=lambda: time.sleep(0.001))
        self.crop_cache = None
        self.seed = None

    def set_seed(self, seed):
        self.seed = seed

    def _augmented_search(self):
        return None

    def __len__(self):
        return 4

    def __getitem__(self, index):
        self.frame_dataset.get_points()
        self.processor.crop_template()
        self.processor.pillarizer()
        return index

    @staticmethod
    def collate_batch(samples):
        return list(samples)


def test_pipeline_parts_time_each_part():
    stub = _StubPipeline()
    reader = stub.frame_dataset.get_points
    batches, parts = train_profile.pipeline_parts(stub, 2, 3)
    assert batches == [[0, 1], [2, 3], [0, 1]] and stub.seed == 0
    assert parts['scan read'] >= 0.004 and parts['crop'] >= 0.006 and parts['pillarize'] >= 0.002
    assert parts['total'] >= sum(parts[p] for p in train_profile.DATA_PARTS)
    assert stub.frame_dataset.get_points is reader   # the stub's own attributes are back
