"""Fault injection, area resume: a training killed with SIGKILL, two trainers on one run folder,
a write cut off midway, unreadable checkpoints on resume and in ``--eval_all``.

Markers as in tests/test_faults_checkpoint.py (``@pytest.mark.fault(outcome)``).
"""
import subprocess
import sys

import pytest

from kill_resume import EPOCHS, bitwise_equal, final_weights, run_and_kill, run_to_end, train_command, train_env
from pcdet_sot.train_utils.run_lock import LOCK_NAME, RunLock
from pcdet_sot.utils import checkpoint as ck
from tiny_synthetic import make_tiny_dataset
from tool_utils import load_tool


train_tool, test_tool = load_tool('train'), load_tool('test')


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp('faults_resume')
    _, cfg_file = make_tiny_dataset(root)
    out = root / 'output'
    return dict(root=root, cfg_file=cfg_file, out=out, runs=out / 'tiny_models' / 'tiny_car')


def _train(tiny, tag, *flags):
    return train_tool.main(['--cfg_file', str(tiny['cfg_file']), '--output_root', str(tiny['out']),
                            '--extra_tag', tag, '--workers', '0', '--fix_random_seed',
                            '--max_iters_per_epoch', '2', *flags])


def _newest_log(run_dir):
    return max(run_dir.glob('train_*.log'), key=lambda p: p.stat().st_mtime).read_text()


@pytest.mark.fault('fallback')
def test_sigkill_mid_training_then_the_same_command_gives_bitwise_equal_weights(tiny):
    """kill -9 in epoch 2 of 4; rerunning the command resumes from epoch 1 and ends on the bytes
    of an uninterrupted run (RNG states of python, numpy, torch, the loader and the dataset)."""
    logs = tiny['root']
    run_to_end(train_command(tiny['cfg_file'], tiny['out'], 'whole'), logs / 'whole.log')
    cmd = train_command(tiny['cfg_file'], tiny['out'], 'killed')
    ckpt_dir = tiny['runs'] / 'killed' / 'ckpt'
    killed = run_and_kill(cmd, logs / 'killed.log', until=(ckpt_dir / 'checkpoint_epoch_1.pth').is_file)
    assert killed, 'the training ended before it could be killed'
    assert not (ckpt_dir / f'checkpoint_epoch_{EPOCHS}.pth').exists()
    run_to_end(cmd, logs / 'killed.log')
    assert 'resumed from' in _newest_log(tiny['runs'] / 'killed')
    assert bitwise_equal(final_weights(ckpt_dir), final_weights(tiny['runs'] / 'whole' / 'ckpt'))


@pytest.mark.fault('error')
def test_a_second_trainer_on_the_same_run_folder_refuses_and_a_killed_one_leaves_no_lock(tiny):
    run_dir = tiny['runs'] / 'locked'
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, time; from pcdet_sot.train_utils.run_lock import RunLock; '
         f'lock = RunLock({str(run_dir)!r}); assert lock.acquire() is None; print("held", flush=True); '
         'time.sleep(600)'], stdout=subprocess.PIPE, env=train_env(), text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        with pytest.raises(RuntimeError, match=f'{run_dir} is in use by another training.*pid {holder.pid}'):
            _train(tiny, 'locked', '--epochs', '1')
        assert not ck.list_checkpoints(run_dir / 'ckpt')
    finally:
        holder.kill()  # SIGKILL: the kernel drops its lock
        holder.wait()
    saved, _ = _train(tiny, 'locked', '--epochs', '1')
    assert [p.name for p in saved] == ['checkpoint_epoch_1.pth']
    with RunLock(run_dir):  # released at the end of the training
        assert (run_dir / LOCK_NAME).is_file()


@pytest.mark.fault('fallback')
def test_the_temp_file_of_a_write_killed_midway_is_removed_on_the_next_start(tiny):
    _train(tiny, 'temp', '--epochs', '1')
    ckpt_dir = tiny['runs'] / 'temp' / 'ckpt'
    stale = ckpt_dir / '.checkpoint_epoch_2.pth.k1ll3d.tmp'
    stale.write_bytes(b'PK\x03\x04 half a checkpoint')
    saved, _ = _train(tiny, 'temp', '--epochs', '2')
    assert not stale.exists() and [p.name for p in saved] == ['checkpoint_epoch_2.pth']
    assert f'removing {stale}' in _newest_log(tiny['runs'] / 'temp')


@pytest.mark.fault('fallback')
@pytest.mark.parametrize('damage', ['text', 'flipped'])
def test_an_unusable_newest_checkpoint_is_skipped_on_resume(damage, tiny):
    tag = f'skip_{damage}'
    _train(tiny, tag, '--epochs', '2')
    ckpt_dir = tiny['runs'] / tag / 'ckpt'
    bad = ckpt_dir / 'checkpoint_epoch_3.pth'
    if damage == 'text':
        bad.write_text('not a checkpoint\n')
    else:  # a real epoch-3 checkpoint with one weight changed after the digest was taken
        state = ck.load_checkpoint(ckpt_dir / 'checkpoint_epoch_2.pth')
        state['epoch'] = 3
        ck.save_checkpoint(state, bad)
        state = ck.load_checkpoint(bad)
        next(iter(state['model_state'].values())).view(-1)[0] += 1
        ck.torch.save(state, bad)
    saved, _ = _train(tiny, tag, '--epochs', '3')
    log = _newest_log(tiny['runs'] / tag)
    assert 'skipping unusable checkpoint' in log and str(bad) in log
    assert f"resumed from {ckpt_dir / 'checkpoint_epoch_2.pth'}" in log
    assert [p.name for p in saved] == ['checkpoint_epoch_3.pth'] and ck.load_checkpoint(bad)['epoch'] == 3


@pytest.mark.fault('fallback')
def test_eval_all_reports_an_unreadable_checkpoint_and_goes_on(tiny):
    _train(tiny, 'eval_all', '--epochs', '2', '--max_ckpt_save_num', '3')
    ckpt_dir = tiny['runs'] / 'eval_all' / 'ckpt'
    (ckpt_dir / 'checkpoint_epoch_3.pth').write_text('not a checkpoint\n')
    results = test_tool.main(['--cfg_file', str(tiny['cfg_file']), '--output_root', str(tiny['out']),
                              '--extra_tag', 'eval_all', '--eval_all', '--max_tracklets', '1'])
    assert list(results) == ['epoch_1', 'epoch_2', 'epoch_3']
    assert 'summary' in results['epoch_1'] and 'summary' in results['epoch_2']
    assert 'cannot read checkpoint' in results['epoch_3']['error']
    assert str(ckpt_dir / 'checkpoint_epoch_3.pth') in results['epoch_3']['error']
