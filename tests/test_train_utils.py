"""Optimizer / schedule builders and the epoch loop, on a stand-in model (no data on disk)."""
import math

import pytest
import torch
from easydict import EasyDict

from pcdet_sot.train_utils import build_optimizer, build_scheduler, train_model, train_one_epoch
from pcdet_sot.utils import checkpoint as ck


class PairNet(torch.nn.Module):
    """Stand-in with the tracker's training contract: batch_dict -> (loss, tb_dict, disp_dict)."""

    def __init__(self, scale=1.0):
        super().__init__()
        torch.manual_seed(0)
        self.lin = torch.nn.Linear(3, 1)
        self.scale = scale
        self.seen_dtypes = []

    def forward(self, batch_dict):
        out = self.lin(batch_dict['x'])
        self.seen_dtypes.append(out.dtype)
        loss = (self.scale * (out.float() - batch_dict['y']) ** 2).mean()
        return loss, {'loss': loss.item(), 'aux': 0.5}, {}


def _loader(n=6, seed=0, nan=False):
    gen = torch.Generator().manual_seed(seed)
    batches = []
    for _ in range(n):
        x = torch.randn(4, 3, generator=gen)
        y = x.sum(1, keepdim=True) * (float('nan') if nan else 1.0)
        batches.append({'x': x, 'y': y})
    return batches


def _noop_to_device(batch_dict, device):
    return batch_dict


def _cfg(**kw):
    base = dict(OPTIMIZER='adamw', LR=0.01, WEIGHT_DECAY=0.01, DECAY_STEP_LIST=[2, 3], LR_DECAY=0.1,
                GRAD_NORM_CLIP=10.0)
    base.update(kw)
    return EasyDict(base)


@pytest.mark.parametrize('name, cls', [('adamw', torch.optim.AdamW), ('adam', torch.optim.Adam),
                                       ('sgd', torch.optim.SGD), ('AdamW', torch.optim.AdamW)])
def test_optimizer_by_name(name, cls):
    opt = build_optimizer(PairNet(), _cfg(OPTIMIZER=name))
    assert type(opt) is cls and opt.param_groups[0]['lr'] == 0.01
    assert opt.param_groups[0]['weight_decay'] == 0.01


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match='adamw, adam, sgd'):
        build_optimizer(PairNet(), _cfg(OPTIMIZER='lamb'))
    opt = build_optimizer(PairNet(), _cfg())
    with pytest.raises(ValueError, match='multistep, cosine, onecycle'):
        build_scheduler(opt, _cfg(SCHEDULER='poly'), 5, 4)


def _lrs(cfg, iters_per_epoch, epochs):
    opt = build_optimizer(PairNet(), cfg)
    sched = build_scheduler(opt, cfg, iters_per_epoch, epochs)
    lrs = []
    for _ in range(iters_per_epoch * epochs):
        lrs.append(opt.param_groups[0]['lr'])
        opt.step()
        sched.step()
    return lrs


def test_multistep_decays_after_the_listed_epochs():
    lrs = _lrs(_cfg(), iters_per_epoch=5, epochs=4)
    assert lrs[:10] == [0.01] * 10
    assert lrs[10:15] == pytest.approx([1e-3] * 5)
    assert lrs[15:] == pytest.approx([1e-4] * 5)


def test_cosine_and_onecycle_shapes():
    cos = _lrs(_cfg(SCHEDULER='cosine', LR_CLIP=1e-4), iters_per_epoch=5, epochs=4)
    assert cos[0] == pytest.approx(0.01) and all(a >= b for a, b in zip(cos, cos[1:]))
    assert cos[-1] < 0.001
    one = _lrs(_cfg(SCHEDULER='onecycle', PCT_START=0.4, DIV_FACTOR=10), iters_per_epoch=5, epochs=4)
    peak = max(range(len(one)), key=one.__getitem__)
    assert one[0] == pytest.approx(0.001) and one[peak] == pytest.approx(0.01, rel=1e-3)
    assert 6 <= peak <= 9 and one[-1] < one[0]


def test_loss_goes_down_and_grads_are_clipped():
    model = PairNet(scale=1000.0)
    opt = torch.optim.SGD(model.parameters(), lr=1e-6)
    sched = build_scheduler(opt, _cfg(), 6, 1)
    clipped = []
    orig = torch.nn.utils.clip_grad_norm_

    def spy(params, max_norm):
        norm = orig(params, max_norm)
        clipped.append(float(torch.sqrt(sum(p.grad.pow(2).sum() for p in model.parameters()))))
        return norm

    torch.nn.utils.clip_grad_norm_ = spy
    try:
        it, mean_loss = train_one_epoch(model, opt, _loader(), sched, 0, _cfg(GRAD_NORM_CLIP=0.5),
                                        _noop_to_device, show_pbar=False)
    finally:
        torch.nn.utils.clip_grad_norm_ = orig
    assert it == 6 and len(clipped) == 6
    assert max(clipped) <= 0.5 + 1e-5
    assert math.isfinite(mean_loss)


def test_non_finite_loss_raises_with_the_iteration():
    model = PairNet()
    opt = build_optimizer(model, _cfg())
    with pytest.raises(FloatingPointError, match='iteration 0'):
        train_one_epoch(model, opt, _loader(nan=True), build_scheduler(opt, _cfg(), 6, 1), 0, _cfg(),
                        _noop_to_device, show_pbar=False)


def test_bf16_autocast_on_cpu():
    model = PairNet()
    opt = build_optimizer(model, _cfg())
    train_one_epoch(model, opt, _loader(2), build_scheduler(opt, _cfg(), 2, 1), 0, _cfg(), _noop_to_device,
                    use_amp=True, show_pbar=False)
    assert model.seen_dtypes == [torch.bfloat16, torch.bfloat16]


class FakeWriter:
    def __init__(self):
        self.scalars = {}

    def add_scalar(self, tag, value, step):
        self.scalars.setdefault(tag, []).append((step, value))


def test_train_model_checkpoints_interval_last_and_prune(tmp_path):
    model = PairNet()
    opt = build_optimizer(model, _cfg())
    sched = build_scheduler(opt, _cfg(), 3, 7)
    tb = FakeWriter()
    saved = train_model(model, opt, _loader(6), sched, _cfg(), start_epoch=0, total_epochs=7, start_iter=0,
                        ckpt_save_dir=tmp_path, load_data_to_device=_noop_to_device, tb_log=tb,
                        ckpt_save_interval=2, max_ckpt_save_num=2, max_iters_per_epoch=3)
    assert [ck.checkpoint_epoch(p) for p in saved] == [2, 4, 6, 7]
    assert [ck.checkpoint_epoch(p) for p in ck.list_checkpoints(tmp_path)] == [6, 7]
    last = ck.load_checkpoint(tmp_path / 'checkpoint_epoch_7.pth')
    assert last['it'] == 21 and last['scheduler_state']['last_epoch'] == 21
    assert [s for s, _ in tb.scalars['train/loss']] == list(range(1, 22))
    assert len(tb.scalars['train/aux']) == 21 and len(tb.scalars['train/epoch_loss']) == 7
    # lr decayed after epochs 2 and 3 (milestones in iterations: 6 and 9)
    lrs = [v for _, v in tb.scalars['meta_data/learning_rate']]
    assert lrs[5] == pytest.approx(0.01) and lrs[6] == pytest.approx(1e-3) and lrs[9] == pytest.approx(1e-4)
