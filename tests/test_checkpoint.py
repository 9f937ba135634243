import os

import pytest
import torch

from pcdet_sot.utils import checkpoint as ck


def _model(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4), torch.nn.Linear(4, 1))


def _train_steps(model, optimizer, scheduler, steps, seed):
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(8, 3, generator=gen)
        loss = model(x).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    model = _model()
    path = ck.save_checkpoint(ck.checkpoint_state(model, epoch=3, it=30), tmp_path / 'ckpt' / 'checkpoint_epoch_3.pth')
    assert path.is_file()
    assert sorted(os.listdir(path.parent)) == ['checkpoint_epoch_3.pth']
    state = ck.load_checkpoint(path)
    assert state['epoch'] == 3 and state['it'] == 30
    for key, val in model.state_dict().items():
        assert torch.equal(state['model_state'][key], val)


def test_failed_save_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / 'checkpoint_epoch_1.pth'
    ck.save_checkpoint(ck.checkpoint_state(_model(0), epoch=1, it=1), path)
    before = path.read_bytes()

    def broken_save(obj, f):
        f.write(b'partial')
        raise OSError('disk full')

    monkeypatch.setattr(ck.torch, 'save', broken_save)
    with pytest.raises(OSError, match='disk full'):
        ck.save_checkpoint(ck.checkpoint_state(_model(1), epoch=1, it=2), path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ['checkpoint_epoch_1.pth']


def test_list_latest_and_prune(tmp_path):
    for epoch in (1, 2, 10, 3):
        ck.save_checkpoint(ck.checkpoint_state(_model(), epoch=epoch, it=epoch), tmp_path / f'checkpoint_epoch_{epoch}.pth')
    (tmp_path / 'notes.txt').write_text('not a checkpoint')
    (tmp_path / 'checkpoint_epoch_x.pth').write_text('bad name')
    assert [ck.checkpoint_epoch(p) for p in ck.list_checkpoints(tmp_path)] == [1, 2, 3, 10]
    assert ck.find_latest_checkpoint(tmp_path).name == 'checkpoint_epoch_10.pth'
    removed = ck.prune_checkpoints(tmp_path, 2)
    assert sorted(p.name for p in removed) == ['checkpoint_epoch_1.pth', 'checkpoint_epoch_2.pth']
    assert [ck.checkpoint_epoch(p) for p in ck.list_checkpoints(tmp_path)] == [3, 10]
    assert ck.find_latest_checkpoint(tmp_path / 'missing') is None


def test_latest_skips_an_unreadable_newest_file(tmp_path, caplog):
    ck.save_checkpoint(ck.checkpoint_state(_model(), epoch=4, it=4), tmp_path / 'checkpoint_epoch_4.pth')
    (tmp_path / 'checkpoint_epoch_5.pth').write_bytes(b'\x80\x02truncated')
    assert ck.find_latest_checkpoint(tmp_path).name == 'checkpoint_epoch_4.pth'
    assert 'checkpoint_epoch_5.pth' in caplog.text
    with pytest.raises(RuntimeError, match='checkpoint_epoch_5.pth'):
        ck.load_checkpoint(tmp_path / 'checkpoint_epoch_5.pth')


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match='nope.pth'):
        ck.load_checkpoint(tmp_path / 'nope.pth')
    torch.save({'weights': 1}, tmp_path / 'other.pth')
    with pytest.raises(RuntimeError, match="other.pth.*model_state"):
        ck.load_checkpoint(tmp_path / 'other.pth')


def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path):
    def make():
        model = _model(0)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[3, 5], gamma=0.1)
        return model, opt, sched

    model_a, opt_a, sched_a = make()
    _train_steps(model_a, opt_a, sched_a, 4, seed=1)
    _train_steps(model_a, opt_a, sched_a, 3, seed=2)

    model_b, opt_b, sched_b = make()
    _train_steps(model_b, opt_b, sched_b, 4, seed=1)
    path = ck.save_checkpoint(ck.checkpoint_state(model_b, opt_b, 1, 4, sched_b), tmp_path / 'checkpoint_epoch_1.pth')
    model_c, opt_c, sched_c = make()
    assert ck.restore_training_state(path, model_c, opt_c, sched_c)[:2] == (1, 4)
    assert opt_c.param_groups[0]['lr'] == pytest.approx(1e-3)
    _train_steps(model_c, opt_c, sched_c, 3, seed=2)
    for key, val in model_a.state_dict().items():
        assert torch.allclose(model_c.state_dict()[key], val, atol=0, rtol=0), key


def test_unwrap_model_handles_data_parallel():
    model = _model()
    assert ck.unwrap_model(torch.nn.DataParallel(model)) is model
    assert ck.unwrap_model(model) is model


def test_checkpoint_files_get_normal_permissions(tmp_path):
    path = ck.save_checkpoint(ck.checkpoint_state(_model()), tmp_path / 'checkpoint_epoch_1.pth')
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_export_weights_is_half_size_and_loads_back(tmp_path):
    model = _model(3)
    opt = torch.optim.AdamW(model.parameters())
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    identity = {'cfg_name': 'toy', 'category': 'Car', 'model_hash': '0123'}
    src = ck.save_checkpoint(ck.checkpoint_state(model, opt, 7, 70, identity=identity),
                             tmp_path / 'checkpoint_epoch_7.pth')
    dst = ck.export_weights(src, tmp_path / 'small.pth')
    state = ck.load_checkpoint(dst)
    assert state['epoch'] == 7 and state['optimizer_state'] is None
    assert state['model_identity'] == identity and state['exported_from'] == 'checkpoint_epoch_7.pth'
    assert state['model_state']['0.weight'].dtype == torch.float16
    assert state['model_state']['1.num_batches_tracked'].dtype == torch.int64
    assert dst.stat().st_size < src.stat().st_size
    fresh = _model(4)
    fresh.load_state_dict(state['model_state'])
    assert fresh[0].weight.dtype == torch.float32
    torch.testing.assert_close(fresh[0].weight, model[0].weight, atol=1e-3, rtol=1e-3)


def test_resume_without_scheduler_state_fast_forwards_the_schedule(tmp_path):
    model = _model()
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    path = ck.save_checkpoint(ck.checkpoint_state(model, opt, epoch=2, it=6), tmp_path / 'checkpoint_epoch_2.pth')
    fresh = _model(1)
    opt2 = torch.optim.SGD(fresh.parameters(), lr=1.0)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt2, milestones=[3, 5], gamma=0.1)
    assert ck.restore_training_state(path, fresh, opt2, sched)[:2] == (2, 6)
    assert sched.last_epoch == 6 and opt2.param_groups[0]['lr'] == pytest.approx(0.01)
