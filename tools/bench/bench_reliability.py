"""Reliability figures, the Reliability group of docs/benchmarks.md (docs/reliability.md says what
they show): the fault inventory, kill -9 during training, tracker memory over a long run. Each part
writes its own section (date, machine, command).

    python tools/bench/bench_reliability.py --write          # all three parts (print only without --write)
    python tools/bench/bench_reliability.py --parts faults   # faults | kill | memory

* **faults**: runs ``pytest tests/test_faults_*.py`` and counts the cases by area (the file
  name's ``<area>``) and by the outcome each declares with ``@pytest.mark.fault('error')`` (a
  named error) or ``@pytest.mark.fault('fallback')`` (a documented fallback). A failed case is
  a fault that was not handled as declared (a silent wrong result or the wrong error); a test
  without the marker is listed as undeclared. New areas only add a ``tests/test_faults_<area>.py``.
* **kill**: a short training of the tiny synthetic config (tests/tiny_synthetic.py) is run once
  uninterrupted, then ``--kills`` times killed with SIGKILL at a random moment of its length
  and run again with the same command; each end is compared bitwise with the uninterrupted one.
* **memory**: one online tracker (shipped Car weights, the tiny config's processor) follows a
  tracklet of the tiny synthetic test split for ``--scans`` scans (its frames forwards, then
  backwards, ...); at fixed scans it reports what the tracker object holds (numpy arrays and
  tensors reachable from its attributes) and the process's resident memory.
"""
import argparse
import platform
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / 'tests'), str(ROOT / 'tools')]  # this checkout's pcdet_sot; tests/ for the tiny data

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from bench_report import BENCH_FILE, DATE, add_write_flag, publish  # noqa: E402
from pcdet_sot.utils.machine import cpu_model  # noqa: E402

PARTS = ('faults', 'kill', 'memory')
SECTIONS = {part: f'## {title} (tools/bench/bench_reliability.py --parts {part})' for part, title in (
    ('faults', 'Fault inventory'), ('kill', 'kill -9 during training'), ('memory', 'Tracker memory over a long run'))}
OUTCOMES = {'error': 'named error', 'fallback': 'documented fallback'}
THREADS = torch.get_num_threads()  # at start: the fault tests may change it


def stamp(command):
    return (f'{DATE}, {cpu_model()}, {THREADS} torch threads, Python '
            f'{platform.python_version()}, torch {torch.__version__}.\n\n`{command}`')


# -------------------------------------------------------------------- faults
class FaultCollector:
    """pytest plugin: each case's area, declared outcome and result."""

    def __init__(self):
        self.declared, self.results = {}, {}

    def pytest_collection_modifyitems(self, items):
        for item in items:
            marker = item.get_closest_marker('fault')
            self.declared[item.nodeid] = marker.args[0] if marker and marker.args else None

    def pytest_runtest_logreport(self, report):
        if report.when == 'call' or report.outcome != 'passed':  # setup errors and skips count too
            self.results.setdefault(report.nodeid, report.outcome)


def fault_rows(pytest_args=()):
    files = sorted((ROOT / 'tests').glob('test_faults_*.py'))
    collector = FaultCollector()
    pytest.main(['-q', '-p', 'no:cacheprovider', *map(str, files), *pytest_args], plugins=[collector])
    rows = []
    for nodeid, outcome in collector.declared.items():
        path, name = nodeid.split('::', 1)
        rows.append(dict(area=Path(path).stem[len('test_faults_'):], case=name, outcome=outcome,
                         result=collector.results.get(nodeid, 'not run')))
    return files, rows


def faults_section(files, rows, command):
    lines = [stamp(command), '',
             f'{len(rows)} bad inputs and faults from {len(files)} files `tests/test_faults_<area>.py`; each case '
             'declares its outcome (`@pytest.mark.fault`). *Failed*: not handled as declared (a silent wrong '
             'result or the wrong error).', '',
             '| area | cases | named error | documented fallback | undeclared | passed | failed | skipped |',
             '|---|---:|---:|---:|---:|---:|---:|---:|']
    for area in sorted({r['area'] for r in rows}) + [None]:
        sel = [r for r in rows if area is None or r['area'] == area]
        count = lambda key, val: sum(r[key] == val for r in sel)  # noqa: E731
        lines.append(f"| {area or '**all**'} | {len(sel)} | {count('outcome', 'error')} | "
                     f"{count('outcome', 'fallback')} | {sum(r['outcome'] not in OUTCOMES for r in sel)} | "
                     f"{count('result', 'passed')} | {count('result', 'failed')} | {count('result', 'skipped')} |")
    lines += ['', '| area | case | outcome | result |', '|---|---|---|---|']
    lines += [f"| {r['area']} | `{r['case']}` | {OUTCOMES.get(r['outcome'], 'undeclared')} | {r['result']} |"
              for r in rows]
    return '\n'.join(lines)


# -------------------------------------------------------------------- kill -9
def kill_section(num_kills, seed, command):
    from kill_resume import EPOCHS, ITERS, bitwise_equal, final_weights, run_and_kill, run_to_end, train_command
    from tiny_synthetic import make_tiny_dataset

    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix='bench_reliability_') as tmp:
        tmp = Path(tmp)
        _, cfg_file = make_tiny_dataset(tmp)
        out, runs = tmp / 'output', tmp / 'output' / 'tiny_models' / 'tiny_car'
        t0 = time.time()
        run_to_end(train_command(cfg_file, out, 'whole'), tmp / 'whole.log')
        length = time.time() - t0  # only to place the kills, not reported
        reference = final_weights(runs / 'whole' / 'ckpt')
        # the kills fall in the training itself, not in the start-up (imports, data): it begins about
        # EPOCHS epoch lengths before the last checkpoint, an epoch length read off the last two
        last, before = (runs / 'whole' / 'ckpt' / f'checkpoint_epoch_{e}.pth' for e in (EPOCHS, EPOCHS - 1))
        epoch_s = last.stat().st_mtime - before.stat().st_mtime
        start = min(max(0.0, last.stat().st_mtime - t0 - EPOCHS * epoch_s) / length, 0.9)
        rows = []
        for k in range(num_kills):
            frac = rng.uniform(start, 0.98)
            cmd, ckpt_dir = train_command(cfg_file, out, f'kill{k}'), runs / f'kill{k}' / 'ckpt'
            deadline = time.time() + frac * length
            killed = run_and_kill(cmd, tmp / f'kill{k}.log', until=lambda: time.time() >= deadline)
            on_disk = sorted(p.name for p in ckpt_dir.iterdir()) if ckpt_dir.is_dir() else []
            run_to_end(cmd, tmp / f'kill{k}.log')
            log = max((runs / f'kill{k}').glob('train_*.log'), key=lambda p: p.stat().st_mtime).read_text()
            resumed = [line.split('resumed from ')[1].split(':')[0] for line in log.splitlines()
                       if 'resumed from ' in line]
            rows.append(dict(frac=frac, killed=killed, on_disk=on_disk,
                             resumed=Path(resumed[-1]).name if resumed else 'start (none usable)',
                             equal=bitwise_equal(final_weights(ckpt_dir), reference)))
    lines = [stamp(command), '',
             f'Tiny synthetic config, {EPOCHS} epochs x {ITERS} iterations, `--fix_random_seed --workers 0`; each '
             f'run killed with SIGKILL at a random point (uniform over the training part of an uninterrupted run: '
             f'from {start:.2f} of its length, after the start-up, to 0.98; seed {seed}), then the same command run again to the end. {sum(r["equal"] for r in rows)} of {len(rows)} '
             f'ends are bitwise equal to the uninterrupted run (names, dtypes, shapes, bytes of every weight).', '',
             '| kill | at (share of a run) | files in ckpt/ after the kill | rerun resumed from | bitwise equal |',
             '|---:|---:|---|---|---|']
    for k, r in enumerate(rows):
        files = ', '.join(r['on_disk']) or '(none)'
        at = f"{r['frac']:.2f}" if r['killed'] else f"{r['frac']:.2f} (run had ended)"
        lines.append(f"| {k + 1} | {at} | {files} | {r['resumed']} | {'yes' if r['equal'] else '**no**'} |")
    return '\n'.join(lines)


# -------------------------------------------------------------------- memory
def held_bytes(obj, depth=0):
    """``(arrays, bytes)`` of numpy arrays and tensors reachable through lists/tuples/dicts."""
    if isinstance(obj, np.ndarray):
        return 1, obj.nbytes
    if torch.is_tensor(obj):
        return 1, obj.numel() * obj.element_size()
    items = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, (list, tuple)) else ()
    if depth > 4:
        return 0, 0
    counts = [held_bytes(v, depth + 1) for v in items]
    return sum(c for c, _ in counts), sum(b for _, b in counts)


def rss_mib():
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


def memory_section(num_scans, command):
    import pcdet_sot
    from pcdet_sot.config import cfg_from_yaml_file
    from pcdet_sot.datasets import build_dataloader
    from tiny_synthetic import make_tiny_dataset

    with tempfile.TemporaryDirectory(prefix='bench_reliability_') as tmp:
        _, cfg_file = make_tiny_dataset(tmp)
        test_set = build_dataloader(cfg_from_yaml_file(cfg_file).DATA_CONFIG, 1, False, training=False)[0]
        trk = max(test_set.tracklets, key=len)
        scans = [test_set.frame_dataset.get_points(trk.seq, f) for f in trk.frames]
        tracker = pcdet_sot.build_tracker(cfg_file, ROOT / 'checkpoints' / 'synthetic' / 'pillartrack_small_car.pth',
                                          device='cpu')
        order = list(range(len(scans))) + list(range(len(scans) - 2, 0, -1))  # forwards, then backwards
        marks = sorted({1, 10, 100, *range(500, num_scans + 1, 500), num_scans})
        rows, statuses = [], {}
        tracker.init(scans[0], trk.boxes[0])
        for step in range(1, num_scans + 1):
            tracker.track(scans[order[step % len(order)]])
            statuses[tracker.last_status] = statuses.get(tracker.last_status, 0) + 1
            if step in marks:
                arrays, nbytes = held_bytes(vars(tracker))
                rows.append((step, arrays, nbytes / 2 ** 20, rss_mib()))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 10
    lines = [stamp(command), '',
             f'One `OnlineTracker` (shipped Car weights, template mode '
             f'`{tracker.template_mode}`) over {num_scans} scans of a {len(scans)}-frame tracklet of the tiny '
             f'synthetic test split, played forwards and backwards. *Held*: numpy arrays and tensors reachable '
             f'from the tracker\'s attributes (crops, template cache); *RSS*: the whole process. '
             f'Frame status counts: {dict(sorted(statuses.items()))}; peak RSS {peak:.0f} MiB.', '',
             '| scans | arrays held | MiB held | RSS MiB |', '|---:|---:|---:|---:|']
    lines += [f'| {s} | {a} | {b:.2f} | {r:.0f} |' for s, a, b, r in rows]
    return '\n'.join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--parts', nargs='+', choices=PARTS, default=list(PARTS))
    parser.add_argument('--kills', type=int, default=5, help='killed and resumed trainings')
    parser.add_argument('--seed', type=int, default=0, help='of the kill points')
    parser.add_argument('--scans', type=int, default=3000, help='scans of the memory run')
    add_write_flag(parser)
    args = parser.parse_args(argv)
    command = 'python tools/bench/bench_reliability.py ' + ' '.join(argv if argv is not None else sys.argv[1:])
    command = command.strip()
    failed = 0
    if 'faults' in args.parts:
        files, rows = fault_rows()
        failed = sum(r['result'] == 'failed' for r in rows)
        publish(SECTIONS['faults'], faults_section(files, rows, command), args.write, BENCH_FILE)
    if 'kill' in args.parts:
        publish(SECTIONS['kill'], kill_section(args.kills, args.seed, command), args.write, BENCH_FILE)
    if 'memory' in args.parts:
        publish(SECTIONS['memory'], memory_section(args.scans, command), args.write, BENCH_FILE)
    return failed


if __name__ == '__main__':
    sys.exit(1 if main() else 0)
