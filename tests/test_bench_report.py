"""The one benchmark-section writer that every tools/bench_*.py uses."""
import datetime
import importlib.util
import re
from pathlib import Path

import pytest

from pcdet_sot.utils.bench_report import BENCH_FILE, DATE, cpu_model, publish, replace_section, write_section

REPO = Path(__file__).resolve().parent.parent
DOC = """# Benchmarks

## A (tools/a.py)

old a

| x |
|---|

## B (tools/b.py)

b stays
"""


def test_replace_keeps_the_other_sections():
    out = replace_section(DOC, '## A (tools/a.py)', 'new a\n')
    assert out == DOC.replace('old a\n\n| x |\n|---|\n', 'new a\n')
    assert replace_section(out, '## A (tools/a.py)', 'new a') == out  # idempotent


def test_replace_the_last_section_and_append_a_new_one():
    out = replace_section(DOC, '## B (tools/b.py)', 'b2')
    assert out.endswith('## B (tools/b.py)\n\nb2\n') and 'old a' in out
    out = replace_section(out, '## C (tools/c.py)', 'c')
    assert out.endswith('## B (tools/b.py)\n\nb2\n\n## C (tools/c.py)\n\nc\n')


def test_a_heading_that_is_a_prefix_of_another_is_not_confused():
    doc = '# B\n\n## A (tools/a.py) extended\n\nkeep\n'
    out = replace_section(doc, '## A (tools/a.py)', 'mine')
    assert 'keep' in out and out.endswith('## A (tools/a.py)\n\nmine\n')


def test_bad_heading():
    with pytest.raises(ValueError, match="one '## ...' line"):
        replace_section(DOC, 'A (tools/a.py)', 'x')


def test_write_section_creates_the_file(tmp_path):
    path = tmp_path / 'docs' / 'bench.md'
    write_section('## T (tools/t.py)', 'body', bench_file=path)
    assert path.read_text() == '# Benchmarks\n\n## T (tools/t.py)\n\nbody\n'


def test_rewriting_every_section_of_the_real_file_with_its_own_body_changes_nothing():
    text = BENCH_FILE.read_text()
    headings = re.findall(r'^## .*$', text, re.M)
    assert headings
    for heading in headings:
        start = text.index(heading + '\n') + len(heading) + 1
        nxt = text.find('\n## ', start)
        body = text[start:] if nxt < 0 else text[start:nxt + 1]
        assert replace_section(text, heading, body) == text, heading


@pytest.mark.parametrize('tool', ['bench_iou', 'bench_data', 'bench_synthetic', 'bench_nuscenes', 'bench_tracker'])
def test_bench_tools_use_the_shared_writer(tool):
    source = (REPO / 'tools' / f'{tool}.py').read_text()
    assert 'from pcdet_sot.utils.bench_report import' in source
    assert 'def write_section' not in source and 'def cpu_model' not in source
    spec = importlib.util.spec_from_file_location(tool, REPO / 'tools' / f'{tool}.py')
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)  # imports resolve; main() is not run
    except ImportError as err:  # an optional extra (nuscenes-devkit) that is not installed
        pytest.skip(f'{tool}: {err}')
    assert module.SECTION.startswith('## ') and f'tools/{tool}.py' in module.SECTION


def test_cpu_model_is_a_name():
    assert isinstance(cpu_model(), str) and cpu_model()


def test_publish_prints_and_writes_only_when_asked(tmp_path, capsys):
    bench = tmp_path / 'benchmarks.md'
    publish('## Speed (tools/bench_x.py)', 'body one\n', write=False, bench_file=bench)
    assert not bench.exists() and 'body one' in capsys.readouterr().out
    publish('## Speed (tools/bench_x.py)', 'body two\n', write=True, bench_file=bench)
    assert bench.read_text() == '# Benchmarks\n\n## Speed (tools/bench_x.py)\n\nbody two\n'


def test_the_date_is_the_day_of_the_run():
    assert DATE == datetime.date.today().isoformat()
