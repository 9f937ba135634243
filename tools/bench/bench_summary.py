"""The summary that opens docs/benchmarks.md, and the speed headline of README.md: the headline
number of each topic copied as written from the sections below it (never typed by hand), each row
citing its section, the machine and the date.

    python tools/bench/bench_summary.py            # print the summary
    python tools/bench/bench_summary.py --write    # write its section and the README's speed headline

It reads the sections with tools/model_zoo.py's reader (the zoo's own cells for the accuracy rows).
A cited section, part, row or column that is absent is an error naming it: rerun the tool that
writes that section, or teach :data:`ROWS` its new format. Run it after any tool that writes a
cited section; tests/test_bench_summary.py fails while the summary is stale.
"""
import argparse
import re
import sys
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[i]) for i in (2, 1)]  # this checkout's pcdet_sot; tools/

import model_zoo as zoo  # noqa: E402
from bench_report import BENCH_FILE, add_write_flag, write_section  # noqa: E402
from tool_utils import run_main  # noqa: E402

SECTION = '## Summary (tools/bench/bench_summary.py)'
README = zoo.README
BEGIN = ('<!-- speed headline: written by `python tools/bench/bench_summary.py --write` from docs/benchmarks.md; '
         'do not edit by hand -->')
END = '<!-- end of the speed headline -->'


class SummaryError(zoo.ZooError):
    """docs/benchmarks.md lacks what a summary row cites (README.md its block: a ``ZooError``)."""


def table(prefix, part, match, columns):
    """A reader of the ``columns`` of the row matching ``match`` in section ``prefix`` (its
    ``### part`` when given): :func:`model_zoo.pick_row`."""
    return lambda doc, what: zoo.picked_cell(zoo.pick_row(doc, prefix, part, match, what), columns)


def sentence(prefix, pattern):
    """A reader of the first group of ``pattern`` in the text of section ``prefix``."""
    def read(doc, what):
        found = zoo.find_section(doc, prefix)
        if found is None:
            return zoo.Cell(zoo.NOT_MEASURED, why=f'{what}: docs/benchmarks.md has no section {prefix!r}')
        hit = re.search(pattern, found[1])
        if hit is None:
            return zoo.Cell(zoo.NOT_MEASURED, why=f"{what}: section '{found[0]}' has no text /{pattern}/")
        return zoo.Cell(hit.group(1), source=found[0])
    return read


def zoo_accuracy(folder):
    return lambda doc, what: zoo.accuracy_cells(doc, folder, 'Car', what)[0]


SPEED = '## Small-model speed: {} (tools/bench/bench_speed.py --parts {})'
RELIABILITY = '## {} (tools/bench/bench_reliability.py --parts {})'
# (topic, what, reader): the headline rows, in the order of docs/benchmarks.md's groups
ROWS = (
    ('Accuracy', 'small PillarTrack Car, synthetic test split, paper protocol: Success / Precision [95%]',
     zoo_accuracy('synthetic')),
    ('Accuracy', "small PillarTrack Car, KITTI replay of the paper's test split: Success / Precision",
     zoo_accuracy('kitti_replay')),
    ('Speed', 'small Car, one object, 1 thread, the real scan: ms per frame / FPS',
     table(SPEED.format('one object, one thread', 'frame'), None,
           {'config': 'PillarTrack small Car', 'weights': 'shipped', 'scans': 'real.*'}, ('today ms', 'today FPS'))),
    ('Speed', 'small Car, 128 objects per scan (`track_batch`), 2 threads: ms per step / object-frames per s',
     table(SPEED.format('many objects per scan', 'batch'), None, {'objects': '128'},
           ('today ms per step', 'today object-frames / s'))),
    ('Speed', 'paper-size PillarTrack Car, one object, 1 thread, the defaults: ms per frame / FPS',
     table('## Tracker speed (tools/bench/bench_tracker.py)', '1 thread(s)',
           {'config': 'pillartrack_car', 'variant': 'fast', 'template mode': 'first_and_previous'},
           ('ms / frame', 'FPS'))),
    ('Speed', 'training, small Car, batch 8, the default workers: s per iteration',
     table('## Training speed (tools/bench/bench_train.py)', None, {'measurement': r'loop, .*\(documented default\)'},
           ('rate or time',))),
    ('Data', 'one frame prepared from a 123k-point scan (read, crops, pillars), Car config: ms of CPU (wall)',
     table('## Data preparation (tools/bench/bench_data.py)', None, {'config': 'car'}, ('**whole frame**',))),
    ('Data', 'synthetic scans generated on one core: frames per s',
     table('## Synthetic data generation (tools/bench/bench_synthetic.py)', None, {}, ('**frames / s**',))),
    ('Reliability', 'fault cases: declared / handled as declared / failed',
     table(RELIABILITY.format('Fault inventory', 'faults'), None, {'area': r'\*\*all\*\*'},
           ('cases', 'passed', 'failed'))),
    ('Reliability', 'trainings killed with SIGKILL and resumed: bitwise equal to an uninterrupted run',
     sentence(RELIABILITY.format('kill -9 during training', 'kill'), r'(\d+ of \d+) ends are bitwise equal')),
)


def summary_rows(doc, topics=None):
    """``[(topic, what, Cell)]`` of :data:`ROWS` (those of ``topics`` when given) read from the
    docs/benchmarks.md text ``doc``; a row whose section, part, row or column is absent is an error."""
    rows = []
    for topic, what, read in ROWS:
        if topics is not None and topic not in topics:
            continue
        cell = read(doc, what)
        if cell.text == zoo.NOT_MEASURED:
            raise SummaryError(f'the summary cannot be written: {cell.why}')
        rows.append((topic, what, cell))
    return rows


def _cite(cell):
    return f"`{cell.source.removeprefix('## ')}`" + (f' / `{cell.part.removeprefix("### ")}`' if cell.part else '')


def _table(doc, rows, with_topic):
    heads = {h: zoo.provenance(b) for h, b in zoo.sections(doc).items()}
    lines = ['| ' + ('topic | ' if with_topic else '') + 'what | number | section | machine, date |',
             '|' + ('---|' if with_topic else '') + '---|---:|---|---|']
    for topic, what, cell in rows:
        number = cell.text.replace('**', '')
        lines.append('| ' + (f'{topic} | ' if with_topic else '') + f'{what} | {number} | {_cite(cell)} | '
                     f'{heads[cell.source]} |')
    return lines


def summary(doc):
    """The body of :data:`SECTION`."""
    intro = ('The headline number of each topic, as the section it cites writes it (copied by '
             '`tools/bench/bench_summary.py`, not typed); the section holds its method, data and command.')
    return '\n'.join([intro, ''] + _table(doc, summary_rows(doc), with_topic=True))


def speed_block(doc):
    """The README's speed headline (markers included): the Speed rows of the summary."""
    lines = [BEGIN, ''] + _table(doc, summary_rows(doc, ('Speed',)), with_topic=False)
    return '\n'.join(lines + ['', 'From the summary of `docs/benchmarks.md` (`python tools/bench/bench_summary.py '
                              '--write`); the cited section names the machine, the data and the command.', '', END])


def replace_block(readme_text, block):
    """``readme_text`` with its speed headline block set to ``block`` (:func:`model_zoo.replace_block`)."""
    return zoo.replace_block(readme_text, block, BEGIN, END, 'speed headline')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_write_flag(parser)
    args = parser.parse_args(argv)
    doc = BENCH_FILE.read_text()
    body, block = summary(doc), speed_block(doc)
    print(body)
    if args.write:
        readme = replace_block(README.read_text(), block)   # refused before either file is written
        write_section(SECTION, body)
        README.write_text(readme)
        print(f'\nwritten to {BENCH_FILE} and {README}')
    return body


if __name__ == '__main__':
    run_main(main)
