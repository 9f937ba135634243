"""tools/train.py and tools/test.py end to end on a tiny synthetic dataset (a few iterations)."""
import json

import numpy as np
import pytest
import pcdet_sot
from pcdet_sot.config import ROOT_DIR
from pcdet_sot.utils import checkpoint as ck
from tiny_synthetic import make_tiny_dataset
from tool_utils import load_tool


train_tool, test_tool = load_tool('train'), load_tool('test')
TEST_FLAGS = ['--max_tracklets', '3']


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp('tools')
    data_dir, cfg_file = make_tiny_dataset(root)
    out = root / 'output'
    common = ['--cfg_file', str(cfg_file), '--output_root', str(out), '--workers', '0', '--fix_random_seed',
              '--max_iters_per_epoch', '2', '--max_ckpt_save_num', '1']
    saved, run_dir = train_tool.main(common)
    return dict(cfg_file=cfg_file, out=out, run_dir=run_dir, common=common, first_saved=saved)


def _test(run, *flags):
    return test_tool.main(['--cfg_file', str(run['cfg_file']), '--output_root', str(run['out']), *TEST_FLAGS, *flags])


def test_train_writes_checkpoints_log_and_prunes(run):
    run_dir = run['run_dir']
    assert run_dir == run['out'] / 'tiny_models' / 'tiny_car' / 'default'
    assert [p.name for p in run['first_saved']] == ['checkpoint_epoch_1.pth', 'checkpoint_epoch_2.pth']
    assert [p.name for p in ck.list_checkpoints(run_dir / 'ckpt')][-1] == 'checkpoint_epoch_2.pth'
    state = ck.load_checkpoint(run_dir / 'ckpt' / 'checkpoint_epoch_2.pth')
    assert state['epoch'] == 2 and state['it'] == 4
    assert state['optimizer_state'] is not None and state['scheduler_state']['last_epoch'] == 4
    logs = list(run_dir.glob('train_*.log'))
    assert logs and 'epoch 2/2: mean loss' in logs[0].read_text()
    assert list((run_dir / 'tensorboard').glob('events.out.tfevents.*'))


def test_rerun_resumes_from_the_newest_checkpoint(run):
    saved, run_dir = train_tool.main(run['common'] + ['--epochs', '3'])
    assert [p.name for p in saved] == ['checkpoint_epoch_3.pth']
    # max_ckpt_save_num 1: only the newest is kept
    assert [p.name for p in ck.list_checkpoints(run_dir / 'ckpt')] == ['checkpoint_epoch_3.pth']
    state = ck.load_checkpoint(run_dir / 'ckpt' / 'checkpoint_epoch_3.pth')
    assert state['it'] == 6
    # the LR schedule continued: DECAY_STEP_LIST [1] -> lr x 0.1 after epoch 1
    assert state['optimizer_state']['param_groups'][0]['lr'] == pytest.approx(0.1 * 0.0005)
    logs = sorted(run_dir.glob('train_*.log'), key=lambda p: p.stat().st_mtime)
    assert 'resumed from' in logs[-1].read_text() and 'checkpoint_epoch_2.pth' in logs[-1].read_text()


def test_test_tool_is_deterministic_and_writes_json(run):
    ckpt = run['run_dir'] / 'ckpt' / 'checkpoint_epoch_3.pth'
    if not ckpt.is_file():
        ckpt = ck.find_latest_checkpoint(run['run_dir'] / 'ckpt')
    first = _test(run, '--ckpt', str(ckpt), '--infer_time')
    name = f'epoch_{ck.checkpoint_epoch(ckpt)}'
    eval_dir = run['run_dir'] / 'eval' / name / 'test' / 'default'
    records_1 = json.loads((eval_dir / 'results.json').read_text())
    second = _test(run, '--ckpt', str(ckpt))
    records_2 = json.loads((eval_dir / 'results.json').read_text())
    assert records_1 == records_2
    assert first[name]['summary'] == second[name]['summary']
    summary = json.loads((eval_dir / 'summary.json').read_text())
    assert summary['tracklets'] == 3 and summary['summary']['classes']['Car']['frames'] == len(records_1)
    assert f'numpy {np.__version__}' in summary['environment'] and 'torch ' in summary['environment']
    assert first[name]['fps_rank0'] > 0
    assert all(r['status'] == 'init' for r in records_1 if r['frame_index'] == 0)
    # batched tracking gives the same boxes up to float rounding
    _test(run, '--ckpt', str(ckpt), '--batch_size', '3', '--eval_tag', 'batched')
    batched = json.loads((eval_dir.parent / 'batched' / 'results.json').read_text())
    np.testing.assert_allclose([r['pred_box'] for r in batched], [r['pred_box'] for r in records_1], atol=1e-3)
    scored = [k for k, r in enumerate(records_1) if r['score'] is not None]
    assert len(scored) == len(records_1) - 3
    np.testing.assert_allclose([batched[k]['score'] for k in scored], [records_1[k]['score'] for k in scored],
                               atol=1e-4)


def test_public_build_tracker_matches_the_evaluation(run, tmp_path):
    ckpt = ck.find_latest_checkpoint(run['run_dir'] / 'ckpt')
    small = ck.export_weights(ckpt, tmp_path / 'small.pth')
    results = _test(run, '--ckpt', str(small), '--eval_tag', 'exported')
    records = json.loads((run['run_dir'] / 'eval' / 'small' / 'test' / 'exported' / 'results.json').read_text())
    tracker = pcdet_sot.build_tracker(run['cfg_file'], small, device='cpu')
    from pcdet_sot.datasets import build_dataloader
    cfg = test_tool.parse_config(['--cfg_file', str(run['cfg_file']), '--ckpt', str(small)])[1]
    test_set = build_dataloader(cfg.DATA_CONFIG, 1, False, training=False)[0]
    t = test_set.tracklets[0]
    boxes = [tracker.init(test_set.frame_dataset.get_points(t.seq, t.frames[0]), t.boxes[0])]
    scores = [None]
    for f in t.frames[1:]:
        boxes.append(tracker.track(test_set.frame_dataset.get_points(t.seq, f)))
        scores.append(tracker.last_score)
    expected = [r for r in records if r['tracklet'] == 0]
    np.testing.assert_allclose(np.stack(boxes), [r['pred_box'] for r in expected], atol=1e-6)
    assert scores[1] is not None
    assert scores == pytest.approx([r['score'] for r in expected], abs=1e-6)
    assert results['small']['summary']['classes']['Car']['frames'] == len(records)


def test_eval_all_and_baselines(run):
    results = _test(run, '--eval_all')
    assert list(results) == [f'epoch_{ck.checkpoint_epoch(p)}' for p in ck.list_checkpoints(run['run_dir'] / 'ckpt')]
    prev = _test(run, '--tracker', 'previous')['previous']
    cv = _test(run, '--tracker', 'constant_velocity')['constant_velocity']
    assert prev['ckpt'] is None and prev['template_mode'] is None
    assert prev['summary']['classes']['Car']['frames'] == cv['summary']['classes']['Car']['frames']
    records = json.loads((run['run_dir'] / 'eval' / 'baseline_previous' / 'test' / 'default' /
                          'results.json').read_text())
    first = {r['tracklet']: r['pred_box'] for r in records if r['frame_index'] == 0}
    assert all(r['pred_box'] == first[r['tracklet']] for r in records)


def test_bad_flags_fail_clearly(run, capsys):
    with pytest.raises(SystemExit):
        _test(run)  # no --ckpt for the network
    assert '--ckpt is required' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _test(run, '--tracker', 'previous', '--ckpt', 'x.pth')
    assert 'takes no --ckpt' in capsys.readouterr().err
    with pytest.raises(ValueError, match='valid: adamw, adam, sgd'):
        train_tool.main(run['common'] + ['--extra_tag', 'bad', '--set', 'OPTIMIZATION.OPTIMIZER', 'lamb'])


def test_readme_tracker_example_runs(run, tmp_path, capsys):
    """The README's build_tracker example, pointed at the tiny config and a tiny checkpoint."""
    text = (ROOT_DIR / 'README.md').read_text()
    block = text.split('### The tracker in your own code')[1].split('```python\n')[1].split('```')[0]
    cfg_literal = "'cfgs/synthetic_models/pillartrack_small_car.yaml'"
    ckpt_literal = "'checkpoints/synthetic/pillartrack_small_car.pth'"
    assert cfg_literal in block and ckpt_literal in block
    small = ck.export_weights(ck.find_latest_checkpoint(run['run_dir'] / 'ckpt'), tmp_path / 'readme.pth')
    code = block.replace(cfg_literal, repr(str(run['cfg_file']))).replace(ckpt_literal, repr(str(small)))
    exec(compile(code, 'README.md', 'exec'), {})
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) >= 1 and all(len(line.split()) >= 3 for line in lines)


def test_use_amp_trains_in_fp32_where_the_cpu_would_emulate_bf16(tmp_path, monkeypatch):
    """tools/train.py --use_amp on a CPU without AVX512-BF16 / AMX: a warning, and the epoch loop
    gets use_amp False (pcdet_sot.utils.cpu_features.training_autocast); with AMX it gets True."""
    import torch
    from pcdet_sot.utils import cpu_features

    _, cfg_file = make_tiny_dataset(tmp_path)
    monkeypatch.setattr(cpu_features, 'is_x86', lambda: True)
    monkeypatch.setattr(torch.cuda, 'is_available', lambda: False)
    seen = []

    class Stop(Exception):
        pass

    def train_model(*args, use_amp, **kwargs):
        seen.append(use_amp)
        raise Stop

    monkeypatch.setattr(train_tool, 'train_model', train_model)
    for amx in (False, True):
        monkeypatch.setattr(torch.cpu, '_is_avx512_bf16_supported', lambda: False)
        monkeypatch.setattr(torch.cpu, '_is_amx_tile_supported', lambda amx=amx: amx)
        with pytest.raises(Stop):
            train_tool.main(['--cfg_file', str(cfg_file), '--output_root', str(tmp_path / 'out'), '--workers', '0',
                             '--extra_tag', f'amx_{amx}', '--use_amp'])
    assert seen == [False, True]
    logs = {p.parent.name: p.read_text() for p in (tmp_path / 'out').rglob('train_*.log')}   # the run's log
    assert sorted(logs) == ['amx_False', 'amx_True'], logs.keys()
    assert 'WARNING  --use_amp / OPTIMIZATION.USE_AMP: bf16 on this CPU' in logs['amx_False']
    assert 'no AVX512-BF16, no AMX) is emulated' in logs['amx_False']
    assert 'training runs in fp32' not in logs['amx_True']
