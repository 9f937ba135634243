"""Fault injection, area checkpoint: crafted, damaged, foreign and mismatched checkpoint files.

Every test here is one fault (or one per parameter) with ``@pytest.mark.fault(outcome)``:
``'error'`` (a named error) or ``'fallback'`` (the documented fallback, e.g. a warning and
going on); tools/bench/bench_reliability.py counts them by area (the file name's ``<area>``).
"""
import json
import logging
import shutil
import zipfile

import pytest
import torch

import pcdet_sot
from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file, set_experiment_names
from pcdet_sot.tracking.builder import build_model
from pcdet_sot.utils import checkpoint as ck
from tiny_synthetic import make_tiny_dataset
from tool_utils import load_tool

CFGS = ROOT_DIR / 'cfgs' / 'synthetic_models'
SHIPPED = ROOT_DIR / 'checkpoints' / 'synthetic'
CAR_CFG, PED_CFG, SMAT_CFG = (CFGS / f'{n}.yaml' for n in ('pillartrack_small_car', 'pillartrack_small_ped',
                                                            'smat_small_car'))


def _cfg(path):
    return set_experiment_names(cfg_from_yaml_file(path), path)


class _TouchOnLoad:
    """Unpickling this opens (creates) ``path``: a stand-in for any code a pickle could run."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, 'w')


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp('faults_ckpt')
    _, cfg_file = make_tiny_dataset(root)
    return dict(cfg_file=cfg_file, out=root / 'output')


def _crafted(tmp_path, name='crafted.pth'):
    marker = tmp_path / 'marker'
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({'epoch': _TouchOnLoad(marker), 'model_state': {}}, path)
    return path, marker


def _train_flags(tiny, tag):
    return ['--cfg_file', str(tiny['cfg_file']), '--output_root', str(tiny['out']), '--extra_tag', tag,
            '--workers', '0', '--max_iters_per_epoch', '1', '--epochs', '1']


ENTRY_POINTS = {
    'load_checkpoint': lambda path, tiny: ck.load_checkpoint(path),
    'build_tracker': lambda path, tiny: pcdet_sot.build_tracker(CAR_CFG, path, device='cpu'),
    'test.py --ckpt': lambda path, tiny: load_tool('test').main(
        ['--cfg_file', str(tiny['cfg_file']), '--output_root', str(tiny['out']), '--ckpt', str(path)]),
    'train.py --ckpt': lambda path, tiny: load_tool('train').main(_train_flags(tiny, 'ckpt') + ['--ckpt', str(path)]),
    'train.py --pretrained_model': lambda path, tiny: load_tool('train').main(
        _train_flags(tiny, 'pretrained') + ['--pretrained_model', str(path)]),
    'export_weights.py': lambda path, tiny: load_tool('export_weights').main(
        ['--ckpt', str(path), '--out', str(path.parent / 'exported.pth')]),
}


@pytest.mark.fault('error')
@pytest.mark.parametrize('entry', list(ENTRY_POINTS))
def test_crafted_pickle_runs_no_code(entry, tiny, tmp_path):
    """A .pth whose pickle would create a file: every loader refuses it, naming the file."""
    path, marker = _crafted(tmp_path)
    with pytest.raises(ck.CheckpointError, match='not a plain checkpoint') as err:
        ENTRY_POINTS[entry](path, tiny)
    assert str(path) in str(err.value) and 'open' in str(err.value)
    assert not marker.exists()


@pytest.mark.fault('fallback')
def test_crafted_pickle_in_the_run_folder_is_skipped_on_resume(tiny):
    """Auto-resume: a crafted newest checkpoint is skipped with a warning; nothing runs."""
    run_dir = tiny['out'] / 'tiny_models' / 'tiny_car' / 'crafted_resume'
    path, marker = _crafted(run_dir / 'ckpt', 'checkpoint_epoch_9.pth')
    saved, _ = load_tool('train').main(_train_flags(tiny, 'crafted_resume'))
    assert not marker.exists()
    assert [p.name for p in saved] == ['checkpoint_epoch_1.pth']  # started from scratch
    log = next(run_dir.glob('train_*.log')).read_text()
    assert 'skipping unusable checkpoint' in log and 'checkpoint_epoch_9.pth is not a plain checkpoint' in log


def _flip_inside_largest_tensor(path, nbytes=4096):
    """XOR ``nbytes`` bytes in the middle of the biggest tensor record of a torch zip file."""
    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if '/data/' in i.filename), key=lambda i: i.file_size)
        assert info.compress_type == zipfile.ZIP_STORED and info.file_size > 2 * nbytes
    with open(path, 'r+b') as f:
        f.seek(info.header_offset + 26)
        name_len, extra_len = (int.from_bytes(f.read(2), 'little') for _ in range(2))
        start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
        f.seek(start)
        data = f.read(nbytes)
        f.seek(start)
        f.write(bytes(b ^ 0xFF for b in data))


@pytest.mark.fault('error')
@pytest.mark.parametrize('loader', ['load_checkpoint', 'build_tracker'])
def test_flipped_bytes_in_a_shipped_checkpoint_are_detected(loader, tmp_path):
    """4 KiB flipped inside a tensor of a copy of the shipped weights: the load names the damaged file."""
    path = tmp_path / 'pillartrack_small_car.pth'
    shutil.copy(SHIPPED / path.name, path)
    _flip_inside_largest_tensor(path)
    with pytest.raises(ck.CheckpointError, match=f'{path}.* is damaged'):
        ENTRY_POINTS[loader](path, None)


@pytest.mark.fault('error')
@pytest.mark.parametrize('content', ['text', 'truncated', 'empty'])
def test_unreadable_file_is_a_named_error(content, tmp_path):
    path = tmp_path / 'checkpoint_epoch_3.pth'
    if content == 'text':
        path.write_text('this is not a checkpoint\n')
    elif content == 'truncated':
        path.write_bytes((SHIPPED / 'pillartrack_small_car.pth').read_bytes()[:100_000])
    else:
        path.write_bytes(b'')
    with pytest.raises(ck.CheckpointError, match=f'cannot read checkpoint {path}') as err:
        ck.load_checkpoint(path)
    # what the file is not, not torch's unpickler error (a text file read as a pickle: 'KeyError: 101')
    says = {'text': "not a PyTorch checkpoint, it is neither the zip archive torch.save writes nor a pickle: it is "
                    "a text file (it begins 'this is not a checkpoint')",
            'empty': 'not a PyTorch checkpoint, the file is empty (0 bytes)'}.get(content)
    assert says is None or says in str(err.value), err.value


@pytest.mark.fault('fallback')
def test_checkpoint_without_digest_loads_with_a_warning(tmp_path, caplog):
    path = tmp_path / 'old.pth'
    torch.save({'model_state': {'w': torch.ones(2)}, 'epoch': 1}, path)
    with caplog.at_level(logging.WARNING):
        state = ck.load_checkpoint(path)
    assert torch.equal(state['model_state']['w'], torch.ones(2))
    assert f'{path} has no digest' in caplog.text


@pytest.mark.fault('fallback')
def test_pedestrian_checkpoint_with_the_car_config_warns(caplog):
    """Documented choice: a warning naming both classes (evaluating across classes is legitimate)."""
    with caplog.at_level(logging.WARNING):
        build_model(_cfg(CAR_CFG), SHIPPED / 'pillartrack_small_ped.pth', device=torch.device('cpu'))
    warning = next(r.getMessage() for r in caplog.records if 'CHECKPOINT MISMATCH' in r.getMessage())
    assert 'pillartrack_small_ped.pth' in warning and "'pillartrack_small_ped' (class Pedestrian" in warning
    assert "in use is 'pillartrack_small_car' (class Car" in warning and 'different class' in warning


@pytest.mark.fault('fallback')
def test_a_checkpoint_under_another_search_frame_warns(caplog):
    """The same MODEL section with the search frame's z relative to the reference box: the weights
    load, but they read LiDAR heights, so the warning names the network input."""
    cfg = _cfg(CAR_CFG)
    cfg.DATA_CONFIG.SEARCH_FRAME_Z, cfg.DATA_CONFIG.POINT_CLOUD_RANGE = 'previous_box', [-3.2, -3.2, -2.0, 3.2, 3.2, 2.0]
    with caplog.at_level(logging.WARNING):
        build_model(cfg, SHIPPED / 'pillartrack_small_car.pth', device=torch.device('cpu'))
    warning = next(r.getMessage() for r in caplog.records if 'CHECKPOINT MISMATCH' in r.getMessage())
    assert 'different network input (DATA_CONFIG search frame and grid)' in warning and 'MODEL section' not in \
        warning.split('different ')[1]
    caplog.clear()
    with caplog.at_level(logging.WARNING):   # its own config: no warning
        build_model(_cfg(CAR_CFG), SHIPPED / 'pillartrack_small_car.pth', device=torch.device('cpu'))
    assert 'CHECKPOINT MISMATCH' not in caplog.text


@pytest.mark.fault('fallback')
def test_test_py_repeats_a_mismatch_under_the_results_and_stores_it(tiny):
    """A CHECKPOINT MISMATCH logged while the checkpoint loads scrolls away before the progress
    bar: tools/test.py says it again after the results table and keeps it in summary.json."""
    out = tiny['out'] / 'mismatch'
    results = load_tool('test').main(['--cfg_file', str(tiny['cfg_file']), '--output_root', str(out), '--ckpt',
                                      str(SHIPPED / 'pillartrack_small_ped.pth'), '--max_tracklets', '1'])
    (result,) = results.values()
    assert result['checkpoint_mismatch'].startswith('CHECKPOINT MISMATCH') and 'different class' in \
        result['checkpoint_mismatch']
    (summary_file,) = out.rglob('summary.json')
    assert json.loads(summary_file.read_text())['checkpoint_mismatch'] == result['checkpoint_mismatch']
    (log,) = out.rglob('log_eval_*.txt')
    text = log.read_text()
    table = text.index('mean by frame')   # the results table's last row
    assert text.count('CHECKPOINT MISMATCH') == 2 and text.rindex('CHECKPOINT MISMATCH') > table
    own = load_tool('test').main(['--cfg_file', str(tiny['cfg_file']), '--output_root', str(tiny['out'] / 'own'),
                                  '--ckpt', str(SHIPPED / 'pillartrack_small_car.pth'), '--max_tracklets', '1'])
    assert list(own.values())[0]['checkpoint_mismatch'] is None


@pytest.mark.fault('error')
def test_smat_config_with_the_small_pillartrack_checkpoint_is_a_short_error():
    """A shape mismatch is summarised (counts, first names, likely cause), not a 79 KB line."""
    path = SHIPPED / 'pillartrack_small_car.pth'
    with pytest.raises(ck.CheckpointError) as err:
        build_model(_cfg(SMAT_CFG), path, device=torch.device('cpu'))
    text = str(err.value)
    assert len(text) < 1500 and str(path) in text and 'does not match the model' in text
    assert '192 missing keys: backbone_2d.' in text and 'shape_mismatch keys' in text and '(+189 more)' in text
    assert "trained with config 'pillartrack_small_car'" in text and "'smat_small_car' in use" in text


@pytest.mark.parametrize('name', ['pillartrack_small_car', 'pillartrack_small_ped'])
def test_shipped_checkpoints_know_their_config_and_carry_a_digest(name, caplog):
    path = SHIPPED / f'{name}.pth'
    state = ck.load_checkpoint(path)
    assert state['digest'] == ck.state_digest(state)
    assert state['model_identity'] == ck.model_identity(_cfg(CFGS / f'{name}.yaml'))
    with caplog.at_level(logging.INFO):
        build_model(_cfg(CFGS / f'{name}.yaml'), path, device=torch.device('cpu'))
    assert 'was trained with config' not in caplog.text and 'does not record' not in caplog.text
