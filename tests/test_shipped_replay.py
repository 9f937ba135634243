"""Each file of checkpoints/kitti_replay/ is the file its row of the KITTI replay table in
docs/benchmarks.md was computed from: its digest is the one the section names, and its Success on
a short render (the first frames of sequence 19, every class; tools/bench/bench_replay.py fingerprint)
is the one the section prints."""
import re
from pathlib import Path

import pytest

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file, set_experiment_names
from pcdet_sot.utils.checkpoint import load_checkpoint, model_identity
from tool_utils import load_tool

ROW = re.compile(r'^\| `(checkpoints/kitti_replay/[^`]+\.pth)` \| (\w+) \| ([0-9a-f]{16}) \| ([0-9.]+) \((\d+)\) \|', re.M)


def section_rows():
    bench = load_tool('bench/bench_replay')
    text = (ROOT_DIR / 'docs' / 'benchmarks.md').read_text()
    start = text.index(bench.SECTION)
    end = text.find('\n## ', start + 1)
    rows = {m.group(1): m.groups()[1:] for m in ROW.finditer(text[start:end if end > 0 else None])}
    return bench, rows


def test_every_shipped_replay_file_has_its_row_and_digest():
    bench, rows = section_rows()
    shipped = sorted(p.relative_to(ROOT_DIR).as_posix() for p in (ROOT_DIR / 'checkpoints' / 'kitti_replay').glob('*.pth'))
    assert sorted(rows) == shipped, 'the table names other files than checkpoints/kitti_replay/ holds'
    for path, (dtype, digest, _, _) in rows.items():
        state = load_checkpoint(ROOT_DIR / path)
        assert state['digest'][:16] == digest, f'{path} is not the file its row was computed from'
        floats = {str(v.dtype).split('.')[-1] for v in state['model_state'].values() if v.is_floating_point()}
        assert floats == {dtype}, path
        cfg_file = ROOT_DIR / 'cfgs' / 'kitti_replay_models' / f'{state["model_identity"]["cfg_name"]}.yaml'
        assert Path(path).stem == cfg_file.stem   # the file is named after its config
        # trained with what its config says today: the MODEL section, the class and the search frame
        assert state['model_identity'] == model_identity(set_experiment_names(cfg_from_yaml_file(cfg_file), cfg_file))


def test_each_shipped_replay_file_scores_its_fingerprint(kitti_root, tmp_path):
    bench, rows = section_rows()
    classes = [c for c in bench.CLASSES if f'checkpoints/kitti_replay/pillartrack_small_{c}.pth' in rows]
    assert classes
    got = bench.fingerprint(classes, kitti=kitti_root, workdir=tmp_path)
    for c in classes:
        _, _, success, frames = rows[f'checkpoints/kitti_replay/pillartrack_small_{c}.pth']
        # another CPU's kernels round differently: at most one frame may cross one IoU threshold
        # (Success moves by 100 / (20 * frames) per crossing)
        one_crossing = 100 / (20 * int(frames)) + 0.006
        assert got[c][1] == int(frames) and got[c][0] == pytest.approx(float(success), abs=one_crossing), c


def test_each_shipped_replay_file_is_made_by_its_documented_command():
    """The training command the tables print for a shipped file (bench_levers.shipped_training)
    builds the identity the file records: its config, class, MODEL section and search frame."""
    import shlex

    from pcdet_sot.config import cfg_from_list

    levers = load_tool('bench/bench_levers')
    for c in levers.CLASSES:
        tokens = shlex.split(levers.shipped_training(c)[0])
        cfg_file = ROOT_DIR / tokens[tokens.index('--cfg_file') + 1]
        cfg = cfg_from_yaml_file(cfg_file)
        cfg_from_list(tokens[tokens.index('--set') + 1:], cfg)
        state = load_checkpoint(ROOT_DIR / 'checkpoints' / 'kitti_replay' / f'pillartrack_small_{c}.pth')
        assert state['model_identity'] == model_identity(set_experiment_names(cfg, cfg_file)), c
        assert state['epoch'] <= int(tokens[tokens.index('--epochs') + 1]), c
