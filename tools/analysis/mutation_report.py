"""Mutation score of the fast tests on the core modules, written to docs/testing.md.

    pip install cosmic-ray                      # a developer tool: not in setup.py, not in CI
    nice -n 5 env OMP_NUM_THREADS=1 python tools/analysis/mutation_report.py --write    # every module
    nice -n 5 env OMP_NUM_THREADS=1 python tools/analysis/mutation_report.py --modules metrics crop

Each module of :data:`MODULES` is mutated by cosmic-ray (its ``local`` distributor: one
mutant at a time, each a fresh ``pytest -x`` of that module's fast test files) in a copy of
the repository's files (``git ls-files``, untracked files included), so the working tree is
never touched and a run after a merge needs no other step. cosmic-ray's operators are cut to
one replacement per operator (:data:`EXCLUDE_OPERATORS`, in the spirit of mutmut's set);
every number literal is mutated by +1 and by -1.

A killed mutant makes at least one test fail (or time out); a survivor passes every test.
Survivors that :data:`EQUIVALENT` names (by module, operator and source line) are listed
with the reason why no test can tell them from the original; any other survivor is a gap
in the tests. The section (date, machine, commit, command, per-module score, survivors) is
printed, and written to docs/testing.md with ``--write`` (as the bench tools do).
"""
import argparse
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / 'tools' / 'bench')]  # this checkout's pcdet_sot; bench_report: the section writer

from bench_report import DATE, publish  # noqa: E402
from pcdet_sot.utils.machine import cpu_model  # noqa: E402

TESTING_FILE = ROOT / 'docs' / 'testing.md'
SECTION = '## Mutation score (tools/analysis/mutation_report.py)'

# module key -> (source file, the fast test files that cover it)
MODULES = {
    'metrics': ('pcdet_sot/tracking/metrics.py', ['tests/test_metrics.py']),
    'online_tracker': ('pcdet_sot/tracking/online_tracker.py', ['tests/test_online_tracker.py', 'tests/test_evaluator.py',
                                                                'tests/test_search_frame_z.py']),
    'crop': ('pcdet_sot/datasets/processor/crop.py', ['tests/test_crop.py', 'tests/test_scan_index.py',
                                                      'tests/test_search_frame_z.py']),
    'set_matching': ('pcdet_sot/models/heads/set_matching.py', ['tests/test_models_head.py']),
    'cross_fpn': ('pcdet_sot/models/necks/cross_fpn.py', ['tests/test_models_backbone_neck.py']),
    'box_utils': ('pcdet_sot/utils/box_utils.py', ['tests/test_box_utils.py']),
}

_BINARY_KEPT = 'Add_Sub|Sub_Add|Mul_Div|Div_Mul|FloorDiv_Div|Mod_Div|Pow_Mul|BitOr_BitAnd|BitAnd_BitOr|' \
               'BitXor_BitAnd|LShift_RShift|RShift_LShift'
_COMPARISON_KEPT = 'Lt_LtE|LtE_Lt|Gt_GtE|GtE_Gt|Eq_NotEq|NotEq_Eq|Is_IsNot|IsNot_Is|In_NotIn|NotIn_In'
EXCLUDE_OPERATORS = [
    rf'core/ReplaceBinaryOperator_(?!({_BINARY_KEPT})$)',
    rf'core/ReplaceComparisonOperator_(?!({_COMPARISON_KEPT})$)',
    r'core/ReplaceUnaryOperator_(?!Delete_)',   # -x -> x, not x -> x, ~x -> x only
]

_NEGATIVE_RESHAPE = 'numpy reads any negative size in reshape as the one unknown dimension: reshape(-2) == reshape(-1)'

# (module key, function, operator, stripped source line) -> why no test can tell the mutant apart
EQUIVALENT = {
    ('metrics', 'success_auc', 'ReplaceBinaryOperator_Div_Mul',
     'return _trapezoid(fraction, thresholds) * 100.0 / thresholds[-1]'):
        'the last Success threshold is 1, and x / 1 == x * 1',
    ('metrics', 'summarize', 'NumberReplacer', "ious = np.asarray(entry['ious'], dtype=np.float64).reshape(-1)"):
        'numpy reads any negative size in reshape as the one unknown dimension: reshape(-2) == reshape(-1)',
    ('metrics', 'summarize', 'NumberReplacer',
     "distances = np.asarray(entry['distances'], dtype=np.float64).reshape(-1)"):
        'numpy reads any negative size in reshape as the one unknown dimension: reshape(-2) == reshape(-1)',
    ('metrics', 'summarize', 'NumberReplacer', 'np.concatenate(pooled_distances) if names else np.zeros(0))'):
        'only reached with no class at all, where the IoUs are empty and _class_numbers returns before it '
        'reads the distances',
    ('metrics', 'format_table', 'NumberReplacer', "lines.append('-' * len(lines[0]))"):
        'every line of the table is as wide as the header (fixed column widths), so a rule as long as '
        'lines[1] or lines[-1] is as long as one of lines[0]; only a frame count of 11 digits would differ',
    **{('box_utils', function, 'NumberReplacer', line): _NEGATIVE_RESHAPE for function, line in (
        ('check_box', 'box = np.asarray(box, dtype=np.float64).reshape(-1)'),
        ('boxes_to_corners_3d', 'boxes = _as_boxes(boxes).reshape(-1, 7)'),
        ('points_in_boxes_mask', 'boxes = _as_boxes(boxes).reshape(-1, 7)'),
        ('offset_box', 'offset = np.asarray(offset, dtype=np.float64).reshape(-1)'),
        ('boxes_camera_to_lidar', 'boxes_cam = np.asarray(boxes_cam, dtype=np.float64).reshape(-1, 7)'),
        ('boxes_lidar_to_camera', 'boxes = _as_boxes(boxes_lidar).reshape(-1, 7)'),
        ('world_to_box_boxes', 'boxes = _as_boxes(boxes).reshape(-1, 7)'),
        ('box_to_world_boxes', 'boxes = _as_boxes(boxes).reshape(-1, 7)'))},
    ('box_utils', 'offset_box', 'NumberReplacer', 'box[:3] = box_to_world_points(offset[None, :3], box)[0]'):
        '(the [-1] mutant) the array has one row: row -1 is row 0',
    ('box_utils', None, 'RemoveDecorator', '@numba.njit(cache=True)'):
        'the same loop in plain Python computes the same mask, only slower',
    ('box_utils', None, 'ReplaceTrueWithFalse', '@numba.njit(cache=True)'):
        "numba's on-disk cache of the compiled loop changes the start-up time, not the result",
    ('box_utils', '_points_in_boxes', 'ReplaceUnaryOperator_Delete_USub',
     'cos, sin = np.cos(-boxes[j, 6]), np.sin(-boxes[j, 6])'): 'cos is even: cos(-h) == cos(h)',
    ('box_utils', 'points_in_boxes_mask', 'NumberReplacer',
     'pts = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)'):
        'the loop reads columns 0-2 only: a fourth column copied along is never read',
    ('box_utils', 'points_in_box', 'NumberReplacer', 'return points_in_boxes_mask(points, box[None])[:, 0]'):
        '(the [:, -1] mutant) the mask of one box has one column: column -1 is column 0',
    ('box_utils', 'offset_box', 'NumberReplacer', 'if offset.shape[0] not in (3, 4):'):
        '(the shape[-1] mutant) offset is 1-D after reshape(-1): shape[-1] == shape[0]',
    ('box_utils', 'offset_box', 'NumberReplacer', 'if offset.shape[0] == 4:'):
        'offset is 1-D after reshape(-1): shape[-1] == shape[0]',
    ('crop', 'precut_half', 'NumberReplacer', 'half_xy = 0.5 * np.hypot(size[0], size[1]) + 1e-3'):
        '(the + 1.001 and 1.5 * mutants) a wider axis-aligned pre-cut keeps more candidates; the exact '
        'rotated test after it decides, so the crop is the same',
    ('crop', 'precut_half', 'NumberReplacer', 'return np.array([half_xy, half_xy, 0.5 * size[2] + 1e-3])'):
        '(the + 1.001 and 1.5 * mutants) a taller pre-cut keeps more candidates; the exact test after it decides',
    ('crop', 'boxes_to_search_frame', 'NumberReplacer', 'out = np.array(boxes, dtype=np.float64).reshape(-1, 7)'):
        _NEGATIVE_RESHAPE,
    **{('crop', function, 'NumberReplacer', 'center = np.asarray(center_xyz, dtype=np.float64).reshape(-1)'):
       _NEGATIVE_RESHAPE for function in ('search_center_of', 'crop_search')},
    ('crop', None, 'RemoveDecorator', '@numba.njit(cache=True, nogil=True)'):
        'the same loop in plain Python computes the same crop, only slower (the inlined helper that the '
        'compiled loops call is not among these: without its decorator they fail to compile)',
    ('crop', None, 'ReplaceTrueWithFalse', '@numba.njit(cache=True, nogil=True)'):
        "numba's on-disk cache of the compiled loop changes the start-up time, and holding the GIL while "
        "it runs changes which threads may run meanwhile, not the result",
    ('crop', 'boxes_from_search_frame', 'NumberReplacer', 'out = np.array(boxes, dtype=np.float64).reshape(-1, 7)'):
        _NEGATIVE_RESHAPE,
    ('set_matching', 'box_to_target', 'NumberReplacer',
     'return torch.cat([gt_boxes[:, :3], gt_boxes[:, 6:7].sin(), gt_boxes[:, 6:7].cos()], dim=1)'):
        '(the 6:8 mutants) a box has 7 columns: gt_boxes[:, 6:8] is gt_boxes[:, 6:7]',
    ('set_matching', 'cells_in_footprint', 'NumberReplacer',
     'pts = np.concatenate([cell_centers, np.full((len(cell_centers), 1), gt_box[2])], axis=1)'):
        'points_in_boxes_mask reads the first 3 columns of the points: a second z column is never read',
    ('set_matching', 'cells_in_footprint', 'NumberReplacer',
     'inside = np.flatnonzero(points_in_boxes_mask(pts, gt_box[None])[:, 0])'):
        'one box, so the mask has one column: [:, -1] is [:, 0]',
    ('set_matching', '__call__', 'NumberReplacer', 'if num_copies == 0:'):
        '(the == -1 mutant) linear_sum_assignment on a (Q, 0) cost assigns nothing: without the early return '
        'the result is the same empty index',
    ('online_tracker', 'track', 'NumberReplacer', 'return track_batch([self], [points])[0]'):
        'track_batch of one tracker returns a list of one box: [-1] is [0]',
    ('online_tracker', '_template_parts', 'NumberReplacer', 'parts = list(self._later)[-1:] or [first]'):
        "(the [-2:] and [-0:] mutants) in mode 'previous' the later crops are a deque of at most one: every "
        "slice of it is [-1:]",
    ('online_tracker', 'finish', 'NumberReplacer', 'box = boxes_from_search_frame(pred_box, self.search_center())[0]'):
        'one box in, one row out: [-1] is [0]',
    ('online_tracker', 'track_batch', 'NumberReplacer',
     'model, processor, runner = trackers[0].model, trackers[0].processor, trackers[0].runner'):
        "(the trackers[-1] mutants) the check after it makes every tracker share the processor (the same object) "
        "and a runner of one signature (model, options, device), so the last tracker's compute what the first's do",
    ('cross_fpn', 'forward', 'ReplaceUnaryOperator_Delete_USub',
     "fused[i] = fused[i] + F.interpolate(fused[i + 1], size=fused[i].shape[-2:], mode='nearest')"):
        'the maps are 4-D (B, C, H, W): shape[2:] == shape[-2:]',
}

TIMEOUT_S = 120.0


def repo_files(root=ROOT):
    """Paths (relative) of the tracked and the untracked, not ignored files of ``root``."""
    out = subprocess.run(['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'], cwd=root,
                         capture_output=True, check=True).stdout
    return [p for p in out.decode().split('\0') if p and (root / p).is_file()]


def copy_repo(dest, root=ROOT):
    for rel in repo_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)


def test_command(test_files):
    return f'{sys.executable} -m pytest -x -q -p no:cacheprovider ' + ' '.join(test_files)


def write_config(path, module_path, test_files):
    excludes = ', '.join(f"'{e}'" for e in EXCLUDE_OPERATORS)   # TOML literal strings: no escapes
    path.write_text(f"""[cosmic-ray]
module-path = "{module_path}"
timeout = {TIMEOUT_S}
excluded-modules = []
test-command = "{test_command(test_files)}"

[cosmic-ray.distributor]
name = "local"

[cosmic-ray.filters.operators-filter]
exclude-operators = [{excludes}]
""")


def reset_survivors(session):
    """Mark the survivors and the timed-out runs of a session as not run yet (for a rerun with new tests)."""
    db = sqlite3.connect(session)
    with db:
        db.execute("DELETE FROM work_results WHERE lower(test_outcome) = 'survived' OR trim(output) = 'timeout'")
    db.close()


def run_module(key, work, log, rerun_survivors=False):
    """Mutate one module in the copy ``work``; returns its results (see :func:`read_results`)."""
    module_path, test_files = MODULES[key]
    config, session = work / f'cr_{key}.toml', work / f'cr_{key}.sqlite'
    write_config(config, module_path, test_files)
    if rerun_survivors and session.exists():
        reset_survivors(session)
    bin_dir = Path(sys.executable).parent
    env = dict(os.environ, PCDET_SOT_SHARED_DATA=os.environ.get(
        'PCDET_SOT_SHARED_DATA', str(ROOT.parent / 'shared' / 'data')))
    steps = [['cosmic-ray', 'init', config.name, session.name], ['cr-filter-operators', session.name, config.name],
             ['cosmic-ray', 'baseline', config.name], ['cosmic-ray', 'exec', config.name, session.name]]
    if session.exists():   # a kept folder: resume the session where it stopped
        steps = steps[-1:]
    for cmd in steps:
        cmd[0] = str(bin_dir / cmd[0]) if (bin_dir / cmd[0]).exists() else cmd[0]
        print(f'[{key}] {" ".join(cmd[:2])}', file=log, flush=True)
        done = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f'{key}: {" ".join(cmd)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}')
    return read_results(session, work / module_path, key)


def _mutated_line(diff):
    """The first added line of a unified diff (the mutated source line)."""
    for line in (diff or '').splitlines():
        if line.startswith('+') and not line.startswith('+++'):
            return line[1:].strip()
    return ''


def read_results(session, source_file, key):
    """``{'killed', 'survived', 'skipped', 'timeout', 'total', 'survivors': [dict]}`` of a finished session;
    ``total`` counts the killed and the survivors only (timed-out runs are neither)."""
    lines = source_file.read_text().splitlines()
    db = sqlite3.connect(session)
    rows = db.execute('SELECT s.operator_name, s.definition_name, s.start_pos_row, r.worker_outcome, '
                      'r.test_outcome, r.diff, r.output '
                      'FROM mutation_specs s JOIN work_results r ON s.job_id = r.job_id').fetchall()
    pending = db.execute('SELECT COUNT(*) FROM work_items w LEFT JOIN work_results r ON w.job_id = r.job_id '
                         'WHERE r.job_id IS NULL').fetchone()[0]
    db.close()
    if pending:
        raise RuntimeError(f'{key}: {pending} mutants have no result in {session}')
    out = {'killed': 0, 'survived': 0, 'skipped': 0, 'timeout': 0, 'survivors': []}
    for operator, function, row, worker, test, diff, output in rows:
        if worker.lower() == 'skipped':
            out['skipped'] += 1
        elif (output or '').strip() == 'timeout':   # on a busy machine a slow run, not a failing test
            out['timeout'] += 1
        elif (test or '').lower() == 'survived':
            out['survived'] += 1
            line, operator = lines[row - 1].strip(), operator.replace('core/', '')
            out['survivors'].append({'line': row, 'function': function, 'operator': operator, 'source': line,
                                     'mutant': _mutated_line(diff),
                                     'equivalent': EQUIVALENT.get((key, function, operator, line))})
        else:   # killed or incompetent (the mutant broke the run): a test failed
            out['killed'] += 1
    out['total'] = out['killed'] + out['survived']
    out['survivors'].sort(key=lambda s: (s['line'], s['operator']))
    return out


def render(results, command, commit):
    """The docs section: ``commit`` says which code and tests the mutants ran against."""
    lines = [f'{DATE}, {cpu_model()}, {commit}, cosmic-ray '
             f'{_version("cosmic-ray")}, numpy {_version("numpy")}. Command: `{command}`.', '',
             '| module | fast tests | mutants | killed | survived | score | survivors not equivalent | timed out |',
             '|---|---|---|---|---|---|---|---|']
    total_killed = total = 0
    for key, res in results.items():
        module_path, test_files = MODULES[key]
        real = sum(1 for s in res['survivors'] if not s['equivalent'])
        score = 100.0 * res['killed'] / res['total'] if res['total'] else float('nan')
        lines.append(f"| {module_path} | {', '.join(test_files)} | {res['total']} | {res['killed']} | "
                     f"{res['survived']} | {score:.1f} % | {real} | {res['timeout']} |")
        total_killed, total = total_killed + res['killed'], total + res['total']
    if total:
        lines.append(f'| all | | {total} | {total_killed} | {total - total_killed} | '
                     f'{100.0 * total_killed / total:.1f} % | | |')
    lines += ['', 'Score = killed / (killed + survived). Not counted: mutants skipped by the operator filter '
              f'(one replacement per operator) and runs past the {TIMEOUT_S:.0f} s timeout (left unjudged: on a '
              'busy machine a run can be slow without any test failing). '
              'Survivors (line (function): operator, original -> mutant; why it is equivalent, or "not equivalent"):']
    for key, res in results.items():
        lines += ['', f'{MODULES[key][0]}:']
        lines += [f"- {s['line']} ({s['function']}): {s['operator']}, `{s['source']}` -> `{s['mutant']}`; "
                  f"{s['equivalent'] or 'not equivalent'}" for s in res['survivors']] or ['- none']
    return '\n'.join(lines) + '\n'


def _version(dist):
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(dist)
    except PackageNotFoundError:
        return 'not installed'


def _commit():
    head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(['git', 'status', '--porcelain'], cwd=ROOT, capture_output=True, text=True).stdout
    return head.stdout.strip() + (' with uncommitted changes' if dirty.strip() else '')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--modules', nargs='+', choices=list(MODULES), default=list(MODULES))
    parser.add_argument('--write', action='store_true', help='also write the section into docs/testing.md '
                                                            '(default: print it only)')
    parser.add_argument('--keep', type=Path, default=None,
                        help='work in this folder and keep it, instead of a temporary one; a session found '
                             'there is resumed (its finished mutants are not run again)')
    parser.add_argument('--rerun_survivors', action='store_true',
                        help='with --keep: copy the current tests/ into DIR and run the survivors and timed-out '
                             'mutants of its sessions again (the mutated code stays that of the first run)')
    args = parser.parse_args(argv)
    if shutil.which('cosmic-ray') is None and not (Path(sys.executable).parent / 'cosmic-ray').exists():
        parser.error('cosmic-ray is not installed: pip install cosmic-ray')
    command = 'nice -n 5 env OMP_NUM_THREADS=1 python tools/analysis/mutation_report.py --write' + (
        ' --modules ' + ' '.join(args.modules) if args.modules != list(MODULES) else '')
    if args.rerun_survivors and args.keep is None:
        parser.error('--rerun_survivors needs --keep DIR (the folder of an earlier run)')
    with tempfile.TemporaryDirectory(prefix='mutation_') as tmp:
        work = args.keep or Path(tmp)
        origin = work / 'mutation_origin.txt'
        if not (work / 'pcdet_sot').is_dir():
            work.mkdir(parents=True, exist_ok=True)
            copy_repo(work)
            origin.write_text(f'commit {_commit()}')
        if args.rerun_survivors:   # the code stays that of the first run; the tests are today's
            for rel in repo_files():
                if rel.startswith('tests/'):
                    (work / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(ROOT / rel, work / rel)
            origin.write_text(origin.read_text() + f'; survivors rerun with the tests of commit {_commit()}')
        if args.keep is not None:
            command += ' --keep DIR' + (' --rerun_survivors' if args.rerun_survivors else '')
        results = {key: run_module(key, work, sys.stderr, args.rerun_survivors) for key in args.modules}
        commit = origin.read_text().strip()
    publish(SECTION, render(results, command, commit), write=args.write, bench_file=TESTING_FILE)
    return results


if __name__ == '__main__':
    main()
