"""What README.md promises: the test command that .ci/run runs in a fresh environment, the model zoo
written by tools/model_zoo.py from docs/benchmarks.md, and docs that name no path of this machine."""
import os
import re
from pathlib import Path

import pytest

from pcdet_sot.config import ROOT_DIR
from tool_utils import load_tool

README = ROOT_DIR / 'README.md'


def _readme_command(title):
    """The one command of the README's ``title`` paragraph (``Tests (...):``)."""
    text = README.read_text()
    block = re.search(rf'^{re.escape(title)}.*?```bash\n(.*?)```', text, re.S | re.M)
    assert block, f'README.md has no {title!r} command block'
    lines = [ln for ln in block.group(1).splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def test_ci_runs_the_readme_test_command_verbatim_in_a_fresh_virtual_environment():
    command = _readme_command('Tests (')
    assert command.startswith('pip install torch==2.13.0 && pip install -e ".[dev,') and 'pytest' in command
    script = (ROOT_DIR / '.ci' / 'run').read_text().splitlines()
    code = [ln.strip() for ln in script if ln.strip() and not ln.lstrip().startswith('#')]
    assert code[-1] == command   # unchanged, and the last thing it does
    venv = next(i for i, ln in enumerate(code) if re.search(r'-m venv "\$venv_dir"$', ln))
    activate = code.index('source "$venv_dir/bin/activate"')
    assert venv < activate < len(code) - 1
    assert '--system-site-packages' not in '\n'.join(code)   # none of the machine's packages
    made = next(ln for ln in code if ln.startswith('venv_dir='))
    assert 'mktemp -d' in made and "trap 'rm -rf \"$venv_dir\"' EXIT" in code   # thrown away afterwards
    assert os.access(ROOT_DIR / '.ci' / 'run', os.X_OK)


def test_the_model_zoo_is_what_the_tool_makes_from_the_benchmark_sections():
    zoo = load_tool('model_zoo')
    block = zoo.zoo_block(zoo.BENCH_FILE.read_text())
    text = README.read_text()
    assert zoo.BEGIN in text and text.index(zoo.BEGIN) < text.index('## The two commands')   # the README opens with it
    assert zoo.replace_block(text, block) == text, 'README.md model zoo is stale: run python tools/model_zoo.py --write'
    rows = [ln for ln in block.splitlines() if ln.startswith('| `cfgs/')]
    shipped = sorted(p.relative_to(ROOT_DIR).as_posix() for p in (ROOT_DIR / 'checkpoints').glob('*/*.pth'))
    assert sorted(re.search(r'`(checkpoints/[^`]+)`', r).group(1) for r in rows) == shipped   # one row per file
    assert 'cfgs/kitti_models` and `cfgs/nuscenes_models`, ship no weights' in text


def test_the_zoo_copies_the_sections_numbers_and_says_when_one_is_absent():
    zoo = load_tool('model_zoo')
    doc = zoo.BENCH_FILE.read_text()
    heading, body = zoo.find_section(doc, zoo.SYNTHETIC_ACCURACY)
    car = next(r for _, rows in zoo.tables(body) for r in rows
               if r[0] == 'Car' and r[1].startswith('PillarTrack, paper'))
    rows = {r['file']: r for r in zoo.zoo_rows(doc)}
    synthetic_car = rows['checkpoints/synthetic/pillartrack_small_car.pth']
    assert synthetic_car['accuracy'].text == f'{car[4]} {car[5]} / {car[6]} {car[7]}'   # as written, intervals too
    assert synthetic_car['config'] == 'cfgs/synthetic_models/pillartrack_small_car.yaml'
    assert synthetic_car['category'] == 'Car'
    # a section that is not there (being rerun): every cell it feeds says so, with the reason
    block = zoo.zoo_block(doc.replace(zoo.REPLAY_TABLE, '## KITTI replay, renamed while it is rerun'))
    replay = [ln for ln in block.splitlines() if 'checkpoints/kitti_replay/' in ln and ln.startswith('| `')]
    assert len(replay) == len(list((ROOT_DIR / 'checkpoints' / 'kitti_replay').glob('*.pth')))
    assert all(ln.count(zoo.NOT_MEASURED) >= 2 for ln in replay)   # Success and baseline
    assert f"docs/benchmarks.md has no section {zoo.REPLAY_TABLE!r}" in block
    assert '61.3 [56.6, 65.5]' not in block
    # a row that is not there
    no_row = doc.replace('| Pedestrian | constant velocity (baseline', '| Pedestrian | another baseline (')
    cells = {r['file']: r for r in zoo.zoo_rows(no_row)}['checkpoints/synthetic/pillartrack_small_ped.pth']
    assert cells['baseline'].text == zoo.NOT_MEASURED and 'no row with class /Pedestrian/' in cells['baseline'].why
    # the replay section as tools/bench/bench_replay.py writes it per render: the first render's part of the
    # class, its bold row (the shipped file)
    heading, body = zoo.find_section(doc, zoo.REPLAY_TABLE)
    row = next(ln for ln in body.split('### Car, render seed 0\n')[1].splitlines()
               if ln.startswith('| **PillarTrack** (the shipped file) |'))
    cells = [c.strip() for c in row.strip('|').split('|')]
    car = {r['file']: r for r in zoo.zoo_rows(doc)}['checkpoints/kitti_replay/pillartrack_small_car.pth']
    assert car['accuracy'].text == f'{cells[3]} / {cells[4]}'
    assert "/ `### Car, render seed 0`:" in zoo.zoo_block(doc)
    # a table whose columns changed is an error, not a guess
    renamed = doc.replace('| frames | Success | 95% interval |', '| frames | AUC | 95% interval |', 1)
    with pytest.raises(zoo.ZooError, match="no column 'Success'.*update tools/model_zoo.py"):
        zoo.zoo_rows(renamed)


def test_the_zoo_refuses_a_readme_without_its_markers():
    zoo = load_tool('model_zoo')
    with pytest.raises(zoo.ZooError, match='no model zoo block'):
        zoo.replace_block('# a README\n', 'block')


def test_the_docs_name_no_absolute_path_of_this_machine():
    roots = {str(p) for base in (ROOT_DIR, ROOT_DIR.resolve()) for p in (base, base.parent) if p != Path('/')}
    roots |= {str(Path.home())} if Path.home() != Path('/') else set()
    docs = [README, *sorted((ROOT_DIR / 'docs').glob('*.md')), *sorted((ROOT_DIR / 'checkpoints').glob('*/*.md'))]
    found = []
    for doc in docs:
        for number, line in enumerate(doc.read_text().splitlines(), 1):
            found += [f'{doc.relative_to(ROOT_DIR)}:{number}: {root}' for root in roots
                      if re.search(rf'(?<![\w./-]){re.escape(root)}(/|\b)', line)]
    assert not found, found


def test_the_speed_section_gives_its_parts_in_order_and_types_no_number():
    text = README.read_text()
    start = text.index('### Speed and deployment')
    section = text[start:]
    summary = load_tool('bench/bench_summary')
    marks = [summary.BEGIN, '**The defaults are the fast path.**', '| knob | effect | outputs |',
             'track_batch(trackers', 'python tools/export_onnx.py', 'Threads and environment:\n\n- ']
    places = [section.find(m) for m in marks]
    assert -1 not in places and places == sorted(places), dict(zip(marks, places))
    written = section[section.index(summary.BEGIN):section.index(summary.END)]
    prose = section.replace(written, '')
    prose = re.sub(r'```.*?```', '', prose, flags=re.S)   # commands and code
    assert not re.search(r'\d+(\.\d+)? ?(ms|FPS|x faster|x slower|GFLOP)', prose), 'a typed number: cite a section'
    assert not re.search(r'^python tools/bench/', section, re.M)   # the benchmark commands are in docs/benchmarks.md
