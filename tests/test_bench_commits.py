"""tools/bench/bench_commits.py: the worker protocol, run on a tiny setup with this checkout on both
sides (the speed ratio of a tree against itself is not asserted: it is noise)."""
import argparse
from pathlib import Path

import numpy as np
import pytest

from bench_report import TOPICS, footer, publish, topic_of
from tool_utils import load_tool

REPO = Path(__file__).resolve().parent.parent
CFG = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
# a perturbed head: every network output's score and box moved a little, in the worker it runs in
PERTURB = '''
from pcdet_sot.tracking.online_tracker import OnlineTracker
_finish = OnlineTracker.finish
def finish(self, pred_box=None, has_foreground=False, score=None):
    if pred_box is not None:
        pred_box = pred_box + 1e-3
    return _finish(self, pred_box, has_foreground, None if score is None else score + 1e-3)
OnlineTracker.finish = finish
'''


@pytest.fixture(scope='module')
def tool():
    return load_tool('bench/bench_commits')


@pytest.fixture(scope='module')
def setup(tool, tmp_path_factory):
    """A scan (a car-sized cluster in sparse ground points), its box, and the tiny entries."""
    tmp = tmp_path_factory.mktemp('bench_commits')
    rng = np.random.default_rng(0)
    box = np.array([10.0, 1.0, -0.8, 4.0, 1.8, 1.6, 0.3], np.float32)
    car = box[:3] + rng.uniform(-0.5, 0.5, (400, 3)) * box[3:6]
    ground = np.c_[rng.uniform(0, 40, (3000, 1)), rng.uniform(-20, 20, (3000, 1)), np.full((3000, 1), -1.6)]
    points = np.c_[np.r_[car, ground], rng.uniform(0, 1, (3400, 1))].astype(np.float32)
    scan = tmp / 'scan.npz'
    np.savez(scan, points=points, boxes=box[None].repeat(2, 0), box=box)
    ckpt = tool.random_weights(CFG, tmp / 'tiny.pth', True)
    entries = [dict(name=f'tiny/{n}', cfg=CFG, ckpt=ckpt, objects=n, set_cfgs=['TEST.FAST_PATH.DENSE_ENGINE', 'eager'])
               for n in (1, 3)]
    return dict(scan=str(scan), entries=entries, log_dir=tmp)


def run(tool, setup, hooks=None):
    return tool.measure({'then': REPO, 'now': REPO}, setup['entries'], setup['scan'], [1], rounds=2, frames=2,
                        warmup=1, parity=2, hooks=hooks, log_dir=setup['log_dir'])


def test_two_workers_of_one_tree_give_a_table_and_agree(tool, setup):
    rows = run(tool, setup)
    name = 'synthetic_models/pillartrack_small_car'
    assert [(r['config'], r['objects'], r['threads']) for r in rows] == [(name, 1, 1), (name, 3, 1)]
    for r in rows:
        assert set(r['files']) == {'then', 'now'}
        assert all(Path(f).resolve() == REPO / 'pcdet_sot' / '__init__.py' for f in r['files'].values())
        assert r['ms']['then'] > 0 and r['ms']['now'] > 0 and r['interval'][0] <= r['ratio'] <= r['interval'][1]
        assert r['parity']['ok'] and r['parity']['centre'] == 0.0, r['parity']
    lines = tool.table(rows).splitlines()
    assert len(lines) == 2 + len(rows) and all(ln.count('|') == lines[0].count('|') for ln in lines)
    assert 'ms at 719f24b (median)' in lines[0] and 'now / then [95%]' in lines[0]


def test_a_perturbed_side_breaks_parity(tool, setup):
    rows = run(tool, setup, hooks={'now': [PERTURB]})
    assert all(not r['parity']['ok'] and r['parity']['score'] > 5e-4 for r in rows), [r['parity'] for r in rows]
    assert all(tool.verdict(r).startswith('**results differ**') for r in rows)


def test_a_worker_imports_the_tree_it_is_given(tool, setup, tmp_path):
    (tmp_path / 'pcdet_sot').mkdir()
    (tmp_path / 'pcdet_sot' / '__init__.py').write_text('raise ImportError("not a tree of pcdet_sot")\n')
    with pytest.raises(RuntimeError, match='not a tree of pcdet_sot'):
        tool.Worker('then', tmp_path, 1, setup['log_dir'])


def test_interval_verdicts_and_the_section_conventions(tool):
    then = [np.full(5, 10.0) + i for i in range(4)]
    assert tool.ratio_interval(then, [t * 0.5 for t in then])[1][1] < 1
    row = dict(parity=None, interval=(0.9, 1.1))
    assert tool.verdict(row) == 'within noise' and tool.verdict(dict(row, interval=(1.1, 1.2))) == '**slower**'
    assert tool.SECTION == '## Speed against 719f24b (tools/bench/bench_commits.py)'
    assert topic_of(tool.SECTION) == 'Speed' and 'tools/bench/bench_commits.py' in TOPICS['Speed']
    assert tool.publish is publish and tool.footer is footer
    parser = argparse.ArgumentParser()
    tool.add_write_flag(parser)
    assert parser.parse_args([]).write is False
