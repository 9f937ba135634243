"""What every benchmark (``tools/bench/``) shares: the machine, the environment and the command of a
run (:func:`footer`), and its own section of docs/benchmarks.md.

Each benchmark owns one ``## <title>`` section; :func:`write_section` replaces that section
(up to the next ``## `` or ``# `` heading outside code blocks) or, when it is absent, adds it at
the end of its topic (the ``# <topic>`` group of :data:`TOPICS` that lists the tool its heading
names), and leaves every other section as it was. A tool prints its section and writes it only
with ``--write`` (:func:`add_write_flag`).
"""
import datetime
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.utils.machine import cpu_model, environment, isa_summary

BENCH_FILE = ROOT_DIR / 'docs' / 'benchmarks.md'
DATE = datetime.date.today().isoformat()  # the day a benchmark ran, in its section


# docs/benchmarks.md's groups: '# <topic>' headings, each holding the sections of these tools (the
# first tool a '## ' heading names); '# Benchmarks', the file's title, holds the summary
TOPICS = {
    'Benchmarks': ('tools/bench/bench_summary.py',),
    'Accuracy': ('tools/bench/bench_accuracy.py', 'tools/bench/bench_replay.py', 'tools/bench/bench_levers.py'),
    'Speed': ('tools/bench/bench_speed.py', 'tools/bench/bench_contention.py', 'tools/bench/bench_fusion.py',
              'tools/bench/bench_gemm.py', 'tools/bench/bench_tracker.py', 'tools/bench/bench_commits.py',
              'tools/bench/bench_train.py', 'tools/analysis/count_flops.py', 'tools/bench/bench_iou.py'),
    'Data': ('tools/bench/bench_data.py', 'tools/bench/bench_nuscenes.py', 'tools/bench/bench_synthetic.py',
             'tools/bench/replay_fidelity.py'),
    'Reliability': ('tools/bench/bench_reliability.py',),
}


def topic_of(heading):
    """The :data:`TOPICS` group of a ``## `` section heading (by the first tool it names), or None."""
    tool = re.search(r'tools/[\w/]+\.py', heading)
    return next((topic for topic, tools in TOPICS.items() if tool and tool.group(0) in tools), None)


def heading_span(text, heading):
    """``(start, end)`` offsets of ``heading`` (a whole ``# `` or ``## `` line) and its body in
    ``text``: up to the next heading of its level or above outside ``` code blocks (a ``# `` line
    in a shell block is a comment), or the end; None if absent."""
    level = len(heading) - len(heading.lstrip('#'))
    found, fenced, pos = None, False, 0
    for line in text.splitlines(keepends=True):
        if line.startswith('```'):
            fenced = not fenced
        elif not fenced and re.match(r'#{1,%d} ' % level, line):
            if found is not None:
                return found, pos
            if line.rstrip('\n') == heading:
                found = pos
        pos += len(line)
    return None if found is None else (found, len(text))


def replace_section(text, heading, body):
    """``text`` with the section ``heading`` (a ``## ...`` line) set to ``body``.

    The old section runs from its heading to the next ``## `` or ``# `` heading (or the end); a
    missing section goes at the end of its topic's ``# `` group when ``text`` has that group
    (:func:`topic_of`), else at the end. Other sections are kept byte for byte.
    """
    if not heading.startswith('## ') or '\n' in heading:
        raise ValueError(f"a benchmark section heading is one '## ...' line, got {heading!r}")
    section = f'{heading}\n\n{body.strip()}\n'
    span = heading_span(text, heading)
    if span is None:
        topic = topic_of(heading)
        group = heading_span(text, f'# {topic}') if topic else None
        end = group[1] if group else len(text)
        head, rest = text[:end].rstrip('\n') + '\n\n', text[end:]
    else:
        head, rest = text[:span[0]], text[span[1]:]
    return (head + section + ('\n' + rest if rest else '')).rstrip('\n') + '\n'


def write_section(heading, body, bench_file=BENCH_FILE):
    """Replace (or append) the section ``heading`` of ``bench_file`` (docs/benchmarks.md)."""
    text = bench_file.read_text() if bench_file.exists() else '# Benchmarks\n'
    bench_file.parent.mkdir(parents=True, exist_ok=True)
    bench_file.write_text(replace_section(text, heading, body))
    return bench_file


def command(argv=None):
    """The command line of this run, tool path relative to the repository, with the thread
    settings of the environment that change timings."""
    argv = list(sys.argv if argv is None else argv)
    tool = Path(argv[0]).resolve()
    tool = tool.relative_to(ROOT_DIR) if tool.is_relative_to(ROOT_DIR) else Path(argv[0])
    env = ''.join(f'{k}={os.environ[k]} ' for k in ('OMP_NUM_THREADS', 'OMP_WAIT_POLICY') if k in os.environ)
    return f"{env}python {' '.join([str(tool)] + argv[1:])}"


def footer(data, machine_note=''):
    """The closing lines of a section: machine (its model, cores and instruction sets,
    :func:`~pcdet_sot.utils.machine.isa_summary`), environment, data, command and date (paths in the
    repository or beside it written relative to it: :func:`relative_paths`)."""
    return (f'Machine: {cpu_model()}, {os.cpu_count()} cores{machine_note}, {isa_summary()}. '
            f'Environment: {environment()}.\n'
            f'Data: {relative_paths(data)}.\nCommand: `{relative_paths(command())}`. Date: {DATE}.')


def add_write_flag(parser):
    parser.add_argument('--write', action='store_true', help='also write the section into docs/benchmarks.md '
                                                            '(default: print it only)')


def display_path(path):
    """``path`` as a section shows it: relative to the repository (``data/...``) or, for the folders
    beside it, with ``../`` (``../shared/data/...``), so that sections do not hold one machine's
    absolute paths; any other path as it is."""
    path = Path(path).resolve()
    for base, prefix in ((ROOT_DIR, ''), (ROOT_DIR.parent, '../')):
        if path.is_relative_to(base):
            return prefix + str(path.relative_to(base))
    return str(path)


def relative_paths(text):
    """``text`` with the absolute paths in the repository or beside it written as
    :func:`display_path` writes them (``data/x``, ``../shared/x``; the repository itself ``.``)."""
    for base, prefix in ((ROOT_DIR, ''), (ROOT_DIR.parent, '../')):
        if base == Path(base.anchor):
            continue
        start = rf'(?<![\w./-]){re.escape(str(base))}'
        text = re.sub(start + '/', prefix, text)                                  # a path in it
        text = re.sub(start + r'(?![\w./-])', prefix.rstrip('/') or '.', text)   # the folder itself
    return text


def publish(heading, body, write=False, bench_file=BENCH_FILE):
    """Print a benchmark's section and, with ``write``, put it in ``bench_file``."""
    print(body)
    if write:
        write_section(heading, body, bench_file)
        print(f'\nwritten to {bench_file}')


def other_runnable():
    """Other runnable processes (``procs_running`` of /proc/stat less this one, the median of 5
    readings 0.2 s apart): what shares the cores now (the load average lags by minutes)."""
    counts = []
    for _ in range(5):
        with open('/proc/stat') as f:
            counts.append(next(int(ln.split()[1]) for ln in f if ln.startswith('procs_running')) - 1)
        time.sleep(0.2)
    return int(np.median(counts))


def load_stamp(count=None):
    """The sentence of :func:`other_runnable` when a part starts (``count``: one read already)."""
    return f'{other_runnable() if count is None else count} other runnable processes when the part started'


def section(intro, header, rows, data, note=''):
    """A part's section: the intro paragraph, a table (``header``: its column titles, a title
    starting with '>' is right-aligned) and the footer."""
    titles = [h.lstrip('>') for h in header]
    align = ['---:' if h.startswith('>') else '---' for h in header]
    return '\n'.join([intro, '', '| ' + ' | '.join(titles) + ' |', '|' + '|'.join(align) + '|', *rows, '',
                      footer(data, note)])


def test_py_records(args, results_path, rerun=False):
    """The per-frame records of one ``tools/test.py`` run (``args``), read from ``results_path``;
    the run is made (one torch thread) unless that file exists or ``rerun``."""
    results_path = Path(results_path)
    if rerun or not results_path.is_file():
        print('running: python tools/test.py ' + ' '.join(args), flush=True)
        subprocess.run([sys.executable, str(ROOT_DIR / 'tools' / 'test.py'), *args], check=True, cwd=ROOT_DIR,
                       env=dict(os.environ, OMP_NUM_THREADS='1'))
    return json.loads(results_path.read_text())


def interval_text(value, interval, sign=''):
    """``value [lo, hi]`` to one decimal (``sign='+'``: signed, for differences)."""
    return f'{value:{sign}.1f} [{interval[0]:{sign}.1f}, {interval[1]:{sign}.1f}]'
