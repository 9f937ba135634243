"""The summary that opens docs/benchmarks.md and the README's speed headline (tools/bench/bench_summary.py):
copied from the sections they cite, never typed."""
import re

import pytest

from bench_report import BENCH_FILE, heading_span
from tool_utils import load_tool


@pytest.fixture(scope='module')
def tool():
    return load_tool('bench/bench_summary')


def test_the_summary_opens_the_file_and_is_what_the_tool_makes(tool):
    doc = BENCH_FILE.read_text()
    assert re.findall(r'^## .*$', doc, re.M)[0] == tool.SECTION   # the first section
    start, end = heading_span(doc, tool.SECTION)
    assert doc[start:end].strip() == f'{tool.SECTION}\n\n{tool.summary(doc)}', \
        'the summary of docs/benchmarks.md is stale: run python tools/bench/bench_summary.py --write'
    readme = tool.README.read_text()
    assert tool.replace_block(readme, tool.speed_block(doc)) == readme, \
        "README.md's speed headline is stale: run python tools/bench/bench_summary.py --write"


def test_every_row_is_in_the_section_it_cites(tool):
    doc = BENCH_FILE.read_text()
    rows = tool.summary_rows(doc)
    assert {topic for topic, _, _ in rows} == {'Accuracy', 'Speed', 'Data', 'Reliability'}
    for topic, what, cell in rows:
        start, end = heading_span(doc, cell.source)
        body = doc[start:end]
        if cell.part:
            body = body[body.index(cell.part + '\n'):]
        for number in re.findall(r'\d+(?:\.\d+)?', cell.text):
            assert re.search(rf'(?<![\d.]){re.escape(number)}(?![\d.]|\.\d)', body), (what, number)
        line = next(ln for ln in tool.summary(doc).splitlines() if f'| {what} |' in ln)
        assert f"`{cell.source.removeprefix('## ')}`" in line   # the row cites its section


def test_the_summary_follows_the_sections_numbers(tool):
    doc = BENCH_FILE.read_text()
    start, end = heading_span(doc, '## Training speed (tools/bench/bench_train.py)')
    section = doc[start:end]
    row = next(ln for ln in section.splitlines() if '(documented default)' in ln)
    changed = doc[:start] + section.replace(row, re.sub(r'\| [\d.]+ s \|', '| 9.876 s |', row, count=1)) + doc[end:]
    assert '| 9.876 s |' in tool.summary(changed) and '9.876' not in tool.summary(doc)


@pytest.mark.parametrize('heading', ['## Synthetic accuracy (tools/bench/bench_accuracy.py)',
                                     '## Small-model speed: one object, one thread (tools/bench/bench_speed.py --parts frame)',
                                     '## kill -9 during training (tools/bench/bench_reliability.py --parts kill)'])
def test_the_tool_refuses_when_a_cited_section_is_absent(tool, heading):
    doc = BENCH_FILE.read_text()
    assert heading in doc
    gone = doc.replace(heading + '\n', '## Renamed while it is rerun\n')
    with pytest.raises(tool.SummaryError, match=re.escape(heading.split(' (')[0])):
        tool.summary(gone)
    with pytest.raises(tool.SummaryError):
        tool.speed_block(gone) if 'speed' in heading else tool.summary_rows(gone)


def test_the_tool_refuses_a_readme_without_its_markers(tool):
    with pytest.raises(tool.zoo.ZooError, match='no speed headline block'):
        tool.replace_block('# a README\n', 'block')
