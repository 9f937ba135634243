"""tools/bench/bench_accuracy.py: the headline table's layout (paper protocol first) on a tiny dataset."""
import numpy as np
import pytest
import torch

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.tracking.builder import build_model
from pcdet_sot.utils.checkpoint import checkpoint_state, save_checkpoint
from tiny_synthetic import NUM_FRAMES, make_tiny_dataset
from tool_utils import load_tool

tool = load_tool('bench/bench_accuracy')


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp('accuracy')
    data_dir, cfg_file = make_tiny_dataset(root)
    torch.manual_seed(0)
    ckpt = root / 'random.pth'
    save_checkpoint(checkpoint_state(build_model(cfg_from_yaml_file(cfg_file), device='cpu')), ckpt)
    return data_dir.parent, cfg_file, ckpt


def test_rows_set_the_protocol_they_name(tiny):
    data_path, cfg_file, _ = tiny
    cfg = tool.row_config(cfg_file, data_path, 'none', 0)
    assert cfg.TEST.MOTION_MODEL == 'none' and cfg.DATA_CONFIG.EVAL_MIN_FIRST_BOX_POINTS == 0
    assert tool.ROWS[0][1:] == ('model', 'none', 0)  # the paper's protocol is the first row
    assert [r[1:] for r in tool.ROWS[1:3]] == [('model', 'constant_velocity', 0), ('model', 'none', 1)]


def test_table_paper_protocol_first_then_the_further_rows(tiny, capsys):
    data_path, cfg_file, ckpt = tiny
    per_class = tool.main(['--classes', 'Car', '--cfg_file', str(cfg_file), '--ckpt', str(ckpt),
                           '--data_path', str(data_path), '--frames', str(NUM_FRAMES), '--batch_size', '2'])
    rows = per_class['Car']
    assert [r['row'] for r in rows] == [r[0] for r in tool.ROWS]
    every, filtered = rows[0]['tracklets'], rows[2]['tracklets']
    assert every >= filtered >= 1 and rows[1]['tracklets'] == rows[3]['tracklets'] == every
    assert rows[3]['success'] != rows[4]['success']  # the two baselines are different trackers
    assert all(r['success_interval'][0] <= r['success'] <= r['success_interval'][1] for r in rows)
    text = capsys.readouterr().out
    lines = [line for line in text.splitlines() if line.startswith('| Car |')]
    assert lines[0].startswith('| Car | PillarTrack, paper protocol') and len(lines) == len(tool.ROWS)
    assert f'numpy {np.__version__}' in text and 'generator version 2' in text and 'Command: `' in text


def test_stale_data_is_refused(tiny, tmp_path):
    data_path, cfg_file, ckpt = tiny
    with pytest.raises(RuntimeError, match='does not make'):
        tool.main(['--classes', 'Car', '--cfg_file', str(cfg_file), '--ckpt', str(ckpt),
                   '--data_path', str(data_path), '--frames', str(NUM_FRAMES + 1)])
