"""The model zoo of README.md: one row per shipped checkpoint, filled from the tool-written
sections of docs/benchmarks.md, never typed by hand.

    python tools/model_zoo.py            # print the block
    python tools/model_zoo.py --write    # and put it between the markers of README.md

Each row's config and class come from the checkpoint itself (its ``model_identity``); its numbers
are copied as written from the sections below (the tables of tools/bench/bench_accuracy.py,
tools/bench/bench_replay.py and tools/bench/bench_speed.py), each cell with a footnote naming its section, the
machine and the date. A number the sections do not hold is written ``not measured``, with the
reason under the table; a section whose table lacks a column the zoo reads is an error (its tool
changed format: teach this tool the new one). tests/test_readme.py checks that README.md holds
what this tool makes from today's docs/benchmarks.md.

* Success / Precision [95%]: the paper's protocol (``TEST.MOTION_MODEL none``, every test
  tracklet), 95% bootstrap intervals over tracklets; the constant-velocity baseline's Success on
  the same tracklets beside it.
* ms per frame: one object, one torch thread, the config's defaults (``TEST.FAST_PATH``, denormal
  flushing on), median end to end.
"""
import argparse
import re
from dataclasses import dataclass
from pathlib import Path

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.utils.checkpoint import load_checkpoint
from tool_utils import run_main

BENCH_FILE = ROOT_DIR / 'docs' / 'benchmarks.md'
README = ROOT_DIR / 'README.md'
BEGIN = ('<!-- model zoo: written by `python tools/model_zoo.py --write` from docs/benchmarks.md; '
         'do not edit by hand -->')
END = '<!-- end of the model zoo -->'
NOT_MEASURED = 'not measured'

# the sections a cell reads, by the start of their heading (the rest may change)
SYNTHETIC_ACCURACY = '## Synthetic accuracy (tools/bench/bench_accuracy.py)'
REPLAY_TABLE = "## KITTI replay: the paper's table (tools/bench/bench_replay.py)"
FRAME_SPEED = '## Small-model speed: one object, one thread (tools/bench/bench_speed.py'
SPELLS_SPEED = '## Small-model speed: slow spells (tools/bench/bench_speed.py'
# checkpoints/<folder>/: the config folder its weights were trained with, and what that data is
FOLDERS = {'synthetic': ('cfgs/synthetic_models', 'synthetic KITTI-format (built-in generator)'),
           'kitti_replay': ('cfgs/kitti_replay_models', 'KITTI replay (real KITTI labels, rendered scans)')}
SHORT_CLASS = {'Pedestrian': 'Ped', 'Cyclist': 'Cyc'}   # bench_speed's row names ('PillarTrack small Ped')
# what each section's numbers are, for the footnotes
ABOUT = {SYNTHETIC_ACCURACY: 'the synthetic test split',
         REPLAY_TABLE: "the KITTI replay of the paper's test split",
         FRAME_SPEED: "the longest synthetic test tracklets of the class, column 'today ms'",
         SPELLS_SPEED: "the longest synthetic Car test tracklets, denormal flushing on (the default), "
                       "column 'median ms'"}


class ZooError(ValueError):
    """docs/benchmarks.md or checkpoints/ are not what the zoo can read."""


@dataclass
class Cell:
    text: str           # the number(s) as the section writes them, or NOT_MEASURED
    source: str = ''    # the section heading it came from
    why: str = ''       # NOT_MEASURED: what is missing
    part: str = ''      # the section's '### ' part it came from, if any


# ------------------------------------------------------------------ reading docs/benchmarks.md
def sections(text, level='## '):
    """``{heading line: body}`` of the ``level`` headings of ``text`` (a body ends at the next
    heading of that level or above, outside ``` code blocks; call it on a section's body for its
    ``### `` parts)."""
    depth, out, heading, fenced = len(level) - 1, {}, None, False
    for line in text.splitlines(keepends=True):
        if line.startswith('```'):
            fenced = not fenced
        elif not fenced and re.match(r'#{1,%d} ' % depth, line):
            heading = line.rstrip('\n') if line.startswith(level) else None
            if heading is not None:
                out[heading] = ''
            continue
        if heading is not None:
            out[heading] += line
    return out


def find_section(text, prefix):
    """``(heading, body)`` of the one ``## `` section whose heading starts with ``prefix`` (None if absent)."""
    found = [(h, b) for h, b in sections(text).items() if h.startswith(prefix)]
    if len(found) > 1:
        raise ZooError(f'docs/benchmarks.md has {len(found)} sections starting {prefix!r}: {[h for h, _ in found]}')
    return found[0] if found else None


def tables(body):
    """The markdown tables of ``body``: ``[(header cells, [row cells])]``."""
    out, lines = [], body.splitlines()
    for i, line in enumerate(lines):
        if line.startswith('|') and i + 1 < len(lines) and re.fullmatch(r'\|(\s*:?-+:?\s*\|)+', lines[i + 1].strip()):
            if i and lines[i - 1].startswith('|'):
                continue
            rows = []
            for row in lines[i + 2:]:
                if not row.startswith('|'):
                    break
                rows.append(_cells(row))
            out.append((_cells(line), rows))
    return out


def _cells(line):
    return [c.strip() for c in line.strip().strip('|').split('|')]


def provenance(body):
    """``'<machine>, <date>'`` of a section's footer (``Machine: X, N cores`` ... ``Date: D``), or
    of its first line when that is a stamp (``D, X, ...``: tools/bench/bench_reliability.py)."""
    machine = re.search(r'^Machine: (.*?, \d+ cores)', body, re.M)
    date = re.search(r'Date: (\d{4}-\d{2}-\d{2})', body)
    stamp = re.match(r'\s*(\d{4}-\d{2}-\d{2}), ([^,\n]+),', body)
    if not (machine or date) and stamp:
        return f'{stamp.group(2)}, {stamp.group(1)}'
    return ', '.join(m.group(1) for m in (machine, date) if m) or 'machine and date not stated'


def _column(header, name, heading):
    for i, title in enumerate(header):
        if title.lower().startswith(name.lower()):
            return i
    raise ZooError(f"docs/benchmarks.md, section '{heading}': its table has no column '{name}' (columns: "
                   f"{', '.join(header)}); the writing tool changed its format: update tools/model_zoo.py")


def _number(header, row, name, heading):
    """The ``name`` column of ``row``, with the interval column after it when there is one."""
    i = _column(header, name, heading)
    text = row[i]
    if i + 1 < len(header) and 'interval' in header[i + 1].lower():
        text += f' {row[i + 1]}'
    return text


def class_part(body, category):
    """``(heading, body)`` of the first ``### <category>`` part of a section (``### Car`` or
    ``### Car, render seed 0``), or None."""
    for heading, part in sections(body, '### ').items():
        if re.fullmatch(rf'### {re.escape(category)}(,.*)?', heading.strip()):
            return heading, part
    return None


def pick_row(doc, prefix, category_part, match, what):
    """``(heading, part, header, row)`` of the first row whose cells fully match the regular
    expressions of ``match`` (``{column: pattern}``) in the first table of section ``prefix`` (its
    first ``### <category_part>`` part when given, :func:`class_part`) that has those columns, or
    a ``Cell`` saying what is missing."""
    found = find_section(doc, prefix)
    if found is None:
        return Cell(NOT_MEASURED, why=f'{what}: docs/benchmarks.md has no section {prefix!r}')
    heading, body = found
    part = ''
    if category_part is not None:
        found = class_part(body, category_part)
        if found is None:
            return Cell(NOT_MEASURED, why=f"{what}: section '{heading}' has no '### {category_part}' part")
        part, body = found
    for header, rows in tables(body):
        if not all(any(h.lower().startswith(k.lower()) for h in header) for k in match):
            continue
        cols = {k: _column(header, k, heading) for k in match}
        for row in rows:
            if len(row) == len(header) and all(re.fullmatch(v, row[cols[k]]) for k, v in match.items()):
                return heading, part, header, row
        wanted = ' and '.join(f"{k} /{v}/" for k, v in match.items())
        return Cell(NOT_MEASURED, why=f"{what}: section '{heading}'{' / ' + part if part else ''} has no row with "
                                      f"{wanted}")
    return Cell(NOT_MEASURED, why=f"{what}: section '{heading}' has no table with the columns {', '.join(match)}")


def picked_cell(picked, columns):
    """The :class:`Cell` of the ``columns`` of a :func:`pick_row` row (its missing-row Cell as it is)."""
    if isinstance(picked, Cell):
        return picked
    heading, part, header, row = picked
    return Cell(' / '.join(_number(header, row, c, heading) for c in columns), source=heading, part=part)


# ------------------------------------------------------------------ one row per checkpoint
def accuracy_cells(doc, folder, category, label):
    """``(model Success / Precision, constant-velocity Success)`` of the paper's protocol."""
    if folder == 'synthetic':
        sub = None
        model = {'class': re.escape(category), 'row': r'PillarTrack, paper protocol.*'}
        baseline = {'class': re.escape(category), 'row': r'constant velocity \(baseline.*'}
        prefix = SYNTHETIC_ACCURACY
    else:
        sub, prefix = category, REPLAY_TABLE
        model = {'tracker': r'\*\*PillarTrack\*\*.*'}   # the bold row: the paper's protocol
        baseline = {'tracker': r'constant_velocity baseline'}
    return (picked_cell(pick_row(doc, prefix, sub, model, f'{label} Success / Precision'), ('Success', 'Precision')),
            picked_cell(pick_row(doc, prefix, sub, baseline, f'{label} constant-velocity Success'), ('Success',)))


def speed_cell(doc, folder, category, label):
    """ms per frame: bench_speed's frame part (synthetic tracklets) for the synthetic weights, its
    slow-spells part (flushing on, the default) for the others."""
    what, short = f'{label} ms per frame', SHORT_CLASS.get(category, category)
    if folder == 'synthetic':
        match = {'config': f'PillarTrack small {short}', 'weights': 'shipped', 'scans': 'synthetic.*'}
        return picked_cell(pick_row(doc, FRAME_SPEED, None, match, what), ('today ms',))
    match = {'checkpoint': f'KITTI-replay {short}.*', 'flush denormals': 'on'}
    return picked_cell(pick_row(doc, SPELLS_SPEED, None, match, what), ('median ms',))


def shipped_checkpoints(root=ROOT_DIR):
    """``checkpoints/<folder>/*.pth`` of every folder of :data:`FOLDERS`; a checkpoint folder the
    zoo does not know is an error."""
    found = sorted((root / 'checkpoints').glob('*/*.pth'))
    unknown = sorted({p.parent.name for p in found} - set(FOLDERS))
    if unknown:
        raise ZooError(f'checkpoints/{unknown[0]}/ holds weights the model zoo does not know: add the folder to '
                       f'FOLDERS in tools/model_zoo.py')
    return found


def zoo_rows(doc, root=ROOT_DIR):
    """One dict per shipped checkpoint: its config, data, class and :class:`Cell` numbers."""
    rows = []
    for path in shipped_checkpoints(root):
        folder = path.parent.name
        identity = load_checkpoint(path).get('model_identity') or {}
        if not identity.get('cfg_name') or not identity.get('category'):
            raise ZooError(f'{path.relative_to(root)} records no config / class the zoo knows: {identity}')
        cfg_dir, data = FOLDERS[folder]
        config = f"{cfg_dir}/{identity['cfg_name']}.yaml"
        if not (root / config).is_file():
            raise ZooError(f'{path.relative_to(root)} was trained with {config}, which is not in the repository')
        category, label = identity['category'], path.relative_to(root).as_posix()
        accuracy, baseline = accuracy_cells(doc, folder, category, label)
        rows.append(dict(config=config, data=data, category=category, accuracy=accuracy, baseline=baseline,
                         speed=speed_cell(doc, folder, category, label), file=label))
    return rows


def zoo_block(doc, root=ROOT_DIR):
    """The README block (markers included) for the docs/benchmarks.md text ``doc``."""
    rows = zoo_rows(doc, root)
    heads = {h: provenance(b) for h, b in sections(doc).items()}
    notes, missing = [], []

    def mark(cell):
        if cell.text == NOT_MEASURED:
            missing.append(cell.why)
            return NOT_MEASURED
        if (cell.source, cell.part) not in notes:
            notes.append((cell.source, cell.part))
        return f'{cell.text} <sup>{notes.index((cell.source, cell.part)) + 1}</sup>'

    lines = [BEGIN, '', '| config | data | class | Success / Precision [95%] | constant-velocity baseline Success '
             '| ms per frame (CPU, 1 thread, defaults) | file |', '|---|---|---|---|---|---:|---|']
    for r in rows:
        cells = [mark(r[k]) for k in ('accuracy', 'baseline', 'speed')]
        lines.append(f"| `{r['config']}` | {r['data']} | {r['category']} | {' | '.join(cells)} | `{r['file']}` |")
    lines += ['', 'Success / Precision: one-pass tracking of the test split under the paper\'s protocol '
              '(`TEST.MOTION_MODEL none`, every test tracklet), x100, 95% bootstrap intervals over tracklets; '
              'the baseline on the same tracklets. Speed: median ms per frame end to end, one object, '
              'one torch thread, the config\'s `TEST.FAST_PATH` defaults. Numbers as docs/benchmarks.md '
              'writes them:', '']
    about = {h: text for h in heads for prefix, text in ABOUT.items() if h.startswith(prefix)}
    lines += [f"{i}. `{h}`{f' / `{part}`' if part else ''}: {about[h]}; {heads[h]}"
              for i, (h, part) in enumerate(notes, 1)]
    if missing:
        lines += ['', 'Not measured:'] + [f'- {why}' for why in missing]
    return '\n'.join(lines + ['', END])


def replace_block(readme_text, block, begin=BEGIN, end=END, what='model zoo'):
    """``readme_text`` with the text between (and including) the markers ``begin`` and ``end``
    (the model zoo's by default) set to ``block``."""
    start, stop = readme_text.find(begin), readme_text.find(end)
    if start < 0 or stop < start:
        raise ZooError(f'README.md has no {what} block: put the lines {begin!r} and {end!r} where it goes')
    return readme_text[:start] + block + readme_text[stop + len(end):]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--write', action='store_true', help='rewrite the block in README.md (default: print it)')
    args = parser.parse_args(argv)
    block = zoo_block(BENCH_FILE.read_text())
    print(block)
    if args.write:
        README.write_text(replace_block(README.read_text(), block))
        print(f'\nwritten to {README}')
    return block


if __name__ == '__main__':
    run_main(main)
