"""tools/analysis/mutation_report.py reads a cosmic-ray session and tabulates it (cosmic-ray itself is not needed)."""
import sqlite3

import pytest

from tool_utils import load_tool


def make_session(path, rows):
    """A session with cosmic-ray's table and column names; ``rows``: (job, function, operator,
    line, worker outcome, test outcome or None (no result yet), diff)."""
    db = sqlite3.connect(path)
    db.execute('CREATE TABLE work_items (job_id TEXT)')
    db.execute('CREATE TABLE mutation_specs (job_id TEXT, definition_name TEXT, operator_name TEXT, '
               'start_pos_row INTEGER)')
    db.execute('CREATE TABLE work_results (job_id TEXT, worker_outcome TEXT, test_outcome TEXT, diff TEXT, '
               'output TEXT)')
    for job, function, operator, line, worker, test, diff in rows:
        db.execute('INSERT INTO work_items VALUES (?)', (job,))
        db.execute('INSERT INTO mutation_specs VALUES (?, ?, ?, ?)', (job, function, operator, line))
        if worker is not None:
            db.execute('INSERT INTO work_results VALUES (?, ?, ?, ?, ?)',
                       (job, worker, test, diff, 'timeout' if job == 'slow' else 'F'))
    db.commit()
    db.close()


def test_score_survivors_and_equivalents(tmp_path):
    tool = load_tool('analysis/mutation_report')
    source = tmp_path / 'mod.py'
    source.write_text('def f(x):\n    return x / 1.0\n\ndef g(x):\n    return x + 2\n')
    session = tmp_path / 's.sqlite'
    make_session(session, [
        ('a', 'f', 'core/ReplaceBinaryOperator_Div_Mul', 2, 'NORMAL', 'SURVIVED', '-    return x / 1.0\n+    return x * 1.0'),
        ('b', 'g', 'core/NumberReplacer', 5, 'NORMAL', 'SURVIVED', '--- a\n+++ b\n-    return x + 2\n+    return x + 3'),
        ('c', 'g', 'core/ReplaceBinaryOperator_Add_Sub', 5, 'NORMAL', 'KILLED', ''),
        ('d', 'g', 'core/ReplaceBinaryOperator_Add_Sub', 5, 'NORMAL', 'INCOMPETENT', ''),
        ('e', 'g', 'core/ReplaceBinaryOperator_Add_Mod', 5, 'SKIPPED', None, None),
        ('slow', 'g', 'core/AddNot', 5, 'NORMAL', 'KILLED', ''),
    ])
    key = ('toy', 'f', 'ReplaceBinaryOperator_Div_Mul', 'return x / 1.0')
    tool.EQUIVALENT[key] = 'x / 1 == x * 1'
    tool.MODULES['toy'] = ('mod.py', ['tests/test_toy.py'])
    res = tool.read_results(session, source, 'toy')
    assert (res['killed'], res['survived'], res['skipped'], res['timeout'], res['total']) == (2, 2, 1, 1, 4)
    assert [(s['line'], s['function'], s['mutant'], s['equivalent']) for s in res['survivors']] == \
        [(2, 'f', 'return x * 1.0', 'x / 1 == x * 1'), (5, 'g', 'return x + 3', None)]
    text = tool.render({'toy': res}, 'python tools/analysis/mutation_report.py', 'commit abc')
    assert '| mod.py | tests/test_toy.py | 4 | 2 | 2 | 50.0 % | 1 | 1 |' in text
    assert '- 5 (g): NumberReplacer, `return x + 2` -> `return x + 3`; not equivalent' in text
    assert '- 2 (f): ReplaceBinaryOperator_Div_Mul, `return x / 1.0` -> `return x * 1.0`; x / 1 == x * 1' in text

    unfinished = tmp_path / 'u.sqlite'
    make_session(unfinished, [('a', 'f', 'core/NumberReplacer', 2, None, None, None)])
    with pytest.raises(RuntimeError, match='toy: 1 mutants have no result'):
        tool.read_results(unfinished, source, 'toy')


def test_survivors_are_reset_for_a_rerun(tmp_path):
    tool = load_tool('analysis/mutation_report')
    session = tmp_path / 's.sqlite'
    make_session(session, [('a', 'f', 'core/NumberReplacer', 2, 'NORMAL', 'SURVIVED', ''),
                           ('b', 'f', 'core/NumberReplacer', 2, 'NORMAL', 'KILLED', ''),
                           ('slow', 'f', 'core/NumberReplacer', 2, 'NORMAL', 'KILLED', '')])
    tool.reset_survivors(session)
    db = sqlite3.connect(session)
    assert db.execute('SELECT job_id FROM work_results').fetchall() == [('b',)]
    db.close()


def test_operator_filter_keeps_one_replacement_per_operator():
    import re
    tool = load_tool('analysis/mutation_report')
    excluded = re.compile('|'.join(f'(?:{e})' for e in tool.EXCLUDE_OPERATORS))
    kept = ['core/ReplaceBinaryOperator_Add_Sub', 'core/ReplaceBinaryOperator_Mul_Div',
            'core/ReplaceComparisonOperator_Lt_LtE', 'core/ReplaceComparisonOperator_Eq_NotEq',
            'core/ReplaceUnaryOperator_Delete_USub', 'core/NumberReplacer', 'core/AddNot']
    dropped = ['core/ReplaceBinaryOperator_Add_Mul', 'core/ReplaceBinaryOperator_Mul_BitXor',
               'core/ReplaceComparisonOperator_Lt_Gt', 'core/ReplaceComparisonOperator_Eq_Is',
               'core/ReplaceUnaryOperator_USub_Invert']
    assert not [op for op in kept if excluded.match(op)]
    assert all(excluded.match(op) for op in dropped)


def test_every_equivalent_names_a_line_of_its_module_and_its_test_files_exist():
    """An entry whose line left the source never matches a survivor: the survivor it explained
    would be reported as a gap, and the stale reason kept (the crop pre-cut moved to precut_half)."""
    tool = load_tool('analysis/mutation_report')
    sources = {key: (tool.ROOT / path).read_text().splitlines() for key, (path, _) in tool.MODULES.items()}
    for key, (_, tests) in tool.MODULES.items():
        assert all((tool.ROOT / t).is_file() for t in tests), key
    stale = [(module, function, line) for module, function, _, line in tool.EQUIVALENT
             if not any(text.strip() == line for text in sources[module])]
    assert not stale
