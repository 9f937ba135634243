"""The one benchmark-section writer that every tools/bench_*.py uses (tools/bench_report.py)."""
import argparse
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from bench_report import BENCH_FILE, command, environment, footer, publish, replace_section, write_section
from tool_utils import load_tool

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
def test_bench_tools_print_by_default_and_write_only_with_the_flag(tool):
    try:
        module = load_tool(tool)  # imports resolve; main() is not run
    except ImportError as err:  # an optional extra (nuscenes-devkit) that is not installed
        pytest.skip(f'{tool}: {err}')
    assert module.SECTION.startswith('## ') and f'tools/{tool}.py' in module.SECTION
    assert module.publish is publish and module.footer is footer  # the shared writer, not a copy
    parser = argparse.ArgumentParser()
    module.add_write_flag(parser)
    assert parser.parse_args([]).write is False and parser.parse_args(['--write']).write is True


def test_footer_names_the_environment_and_the_command(monkeypatch):
    monkeypatch.setattr('sys.argv', [str(REPO / 'tools' / 'bench_x.py'), '--runs', '3'])
    monkeypatch.setenv('OMP_NUM_THREADS', '1')
    monkeypatch.delenv('OMP_WAIT_POLICY', raising=False)
    text = footer('scan 0000/000000')
    assert f'numpy {np.__version__}' in text and f'torch {torch.__version__}' in text
    assert 'Data: scan 0000/000000.' in text
    assert command() == 'OMP_NUM_THREADS=1 python tools/bench_x.py --runs 3' and f'`{command()}`' in text
    assert environment(packages=('numpy', 'no-such-package-xyz')) == environment(packages=('numpy',))


def test_publish_prints_and_writes_only_when_asked(tmp_path, capsys):
    bench = tmp_path / 'benchmarks.md'
    publish('## Speed (tools/bench_x.py)', 'body one\n', write=False, bench_file=bench)
    assert not bench.exists() and 'body one' in capsys.readouterr().out
    publish('## Speed (tools/bench_x.py)', 'body two\n', write=True, bench_file=bench)
    assert bench.read_text() == '# Benchmarks\n\n## Speed (tools/bench_x.py)\n\nbody two\n'
