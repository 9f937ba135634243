"""The one benchmark-section writer that every benchmark uses (tools/bench/bench_report.py)."""
import argparse
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from bench_report import (BENCH_FILE, TOPICS, command, display_path, footer, heading_span, publish, replace_section,
                          topic_of, write_section)
from pcdet_sot.utils.machine import environment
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
        start, end = heading_span(text, heading)
        assert replace_section(text, heading, text[start + len(heading) + 1:end]) == text, heading


GROUPED = """# Benchmarks

intro

# Accuracy

accuracy intro

## A (tools/bench/bench_accuracy.py)

old a

```bash
# a comment line in a shell block
run a
```

# Speed

speed intro

## S (tools/bench/bench_speed.py --parts frame)

s stays
"""


def test_a_section_is_replaced_in_its_group_and_does_not_swallow_the_next_group():
    out = replace_section(GROUPED, '## A (tools/bench/bench_accuracy.py)', 'new a')
    assert out == GROUPED.replace(GROUPED[GROUPED.index('old a'):GROUPED.index('# Speed')], 'new a\n\n')
    assert '# Speed\n\nspeed intro\n\n## S' in out and replace_section(out, '## A (tools/bench/bench_accuracy.py)',
                                                                         'new a') == out
    assert replace_section(GROUPED, '## S (tools/bench/bench_speed.py --parts frame)', 's2').endswith('## S (tools/'
                                                                                                       'bench/bench_speed.py --parts frame)\n\ns2\n')


def test_a_new_section_goes_at_the_end_of_its_topic():
    out = replace_section(GROUPED, '## L (tools/bench/bench_levers.py)', 'levers')
    assert out.index('## A (') < out.index('## L (tools/bench/bench_levers.py)\n\nlevers\n\n# Speed') < out.index('## S (')
    summary = replace_section(GROUPED, '## Summary (tools/bench/bench_summary.py)', 'sum')
    assert '# Benchmarks\n\nintro\n\n## Summary (tools/bench/bench_summary.py)\n\nsum\n\n# Accuracy' in summary
    # a file without that group, or a heading naming no known tool: at the end, as before
    assert replace_section(GROUPED, '## Z (tools/z.py)', 'z').endswith('s stays\n\n## Z (tools/z.py)\n\nz\n')
    assert topic_of('## Z (tools/z.py)') is None and topic_of('## T (tools/bench/bench_train.py)') == 'Speed'


def test_every_benchmark_section_has_a_topic_and_sits_in_it():
    written = set()
    for path in sorted((REPO / 'tools').rglob('*.py')):
        text = path.read_text()
        if 'publish(' in text and 'bench_file=' not in text.split('publish(', 1)[1].split('\n', 1)[0]:
            written.add(path.relative_to(REPO).as_posix())
    assert 'tools/bench/bench_speed.py' in written and 'tools/bench/bench_levers.py' in written
    listed = {tool for tools in TOPICS.values() for tool in tools}
    assert written - {'tools/bench/bench_report.py'} <= listed, written - listed   # a new tool: add it to TOPICS
    text = BENCH_FILE.read_text()
    groups = [line[2:] for line in text.splitlines() if line.startswith('# ')]
    assert groups == list(TOPICS), groups
    for topic in TOPICS:
        start, end = heading_span(text, f'# {topic}')
        for heading in re.findall(r'^## .*$', text[start:end], re.M):
            assert topic_of(heading) == topic, (heading, topic)


def test_the_benchmarks_file_holds_no_tombstones():
    prose = [ln for ln in BENCH_FILE.read_text().splitlines() if not ln.startswith('|')]
    found = [ln for ln in prose if re.search(r'stood here|formerly|\b(is|are|were|was) (removed|moved)\b', ln)]
    assert not found, found


@pytest.mark.parametrize('tool', [f'bench/{name}' for name in ('bench_iou', 'bench_data', 'bench_synthetic', 'bench_nuscenes',
                                                                'bench_tracker', 'bench_accuracy', 'bench_replay',
                                                                'replay_fidelity')])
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
    monkeypatch.setattr('sys.argv', [str(REPO / 'tools' / 'bench' / 'bench_x.py'), '--runs', '3'])
    monkeypatch.setenv('OMP_NUM_THREADS', '1')
    monkeypatch.delenv('OMP_WAIT_POLICY', raising=False)
    text = footer('scan 0000/000000')
    assert f'numpy {np.__version__}' in text and f'torch {torch.__version__}' in text
    assert 'Data: scan 0000/000000.' in text
    assert command() == 'OMP_NUM_THREADS=1 python tools/bench/bench_x.py --runs 3' and f'`{command()}`' in text
    assert environment(packages=('numpy', 'no-such-package-xyz')) == environment(packages=('numpy',))


@pytest.mark.parametrize('flags, expected', [
    (['avx2'], 'AVX2 yes, AVX-512 no, AVX512-BF16 no, AMX no'),
    (['avx2', 'avx512f', 'avx512_bf16', 'amx_tile'], 'AVX2 yes, AVX-512 yes, AVX512-BF16 yes, AMX yes'),
    (['avx512f'], 'AVX2 no, AVX-512 yes, AVX512-BF16 no, AMX no'),
    (None, 'instruction sets unknown (no /proc/cpuinfo)')])
def test_the_footers_machine_line_names_the_cpu_and_its_instruction_sets(monkeypatch, flags, expected):
    """Every speed table's Machine line (the one footer of every benchmark) says which of AVX2 /
    AVX-512 / AVX512-BF16 / AMX the CPU has: the kernels its fp32 and bf16 timings ran on."""
    asked = []
    monkeypatch.setattr('pcdet_sot.utils.machine.cpu_model', lambda: 'Test CPU 9000')
    monkeypatch.setattr('pcdet_sot.utils.machine.cpu_flags',
                        lambda wanted: asked.append(wanted) or (None if flags is None else [f for f in wanted if f in flags]))
    monkeypatch.setattr('bench_report.cpu_model', lambda: 'Test CPU 9000')
    monkeypatch.setattr('os.cpu_count', lambda: 3)
    text = footer('x', ' (1 used)')
    assert text.startswith(f'Machine: Test CPU 9000, 3 cores (1 used), {expected}. Environment: '), text
    assert asked == [('avx2', 'avx512f', 'avx512_bf16', 'amx_tile')]
    assert text.count('AVX2') == (flags is not None)   # once, in the shared line


def test_bench_tracker_names_the_flags_only_in_the_footer():
    """bench_tracker added its own flag list beside the footer's; the footer's line is the one place."""
    source = (REPO / 'tools' / 'bench' / 'bench_tracker.py').read_text()
    assert 'cpu_flags' not in source


def test_publish_prints_and_writes_only_when_asked(tmp_path, capsys):
    bench = tmp_path / 'benchmarks.md'
    publish('## Speed (tools/bench/bench_x.py)', 'body one\n', write=False, bench_file=bench)
    assert not bench.exists() and 'body one' in capsys.readouterr().out
    publish('## Speed (tools/bench/bench_x.py)', 'body two\n', write=True, bench_file=bench)
    assert bench.read_text() == '# Benchmarks\n\n## Speed (tools/bench/bench_x.py)\n\nbody two\n'


def test_bench_tracker_writes_only_what_it_measured():
    tool = load_tool('bench/bench_tracker')
    args = tool.parse_args(['--threads', '1', '--variants', 'reference', 'fast', '--parity_pairs', '0',
                            '--profile', '0'])
    a, b = args.configs
    entries = []
    for cfg, scale in ((a, 1.0), (b, 1.2)):
        for variant, speed in (('reference', 1.0), ('fast', 0.8)):
            e = tool.Entry(cfg, variant, tracker=None, runner=None, flop_fn=None)
            e.times = [0.1 * scale * speed] * 3
            e.stages = [dict(crop=0.001, network=0.05)] * 3
            e.status.update(ok=3)
            entries.append(e)
    measured = dict(gemm={(dt, 1): 100.0 for dt in ('float32', 'bfloat16', 'int8')},
                    blocks={1: dict(entries=entries, gflops={(e.config, e.variant): 2.0 for e in entries})},
                    profiles={}, parity='', load=0, num_points=123, batches=None)
    device = torch.device('cpu')
    tables = tool.tabulate(args, device, list(args.variants), measured)
    body = tool.render(args, device, measured, tables)
    assert 'FPS ratio at most 1.20x' in body and 'a GFLOP ratio of 1.00x' in body
    assert '0 other runnable processes when the part started' in body and 'was loaded' not in body
    assert '**The machine was loaded**' in tool.render(args, device, dict(measured, load=1), tables)
    for unmeasured in ('tends to the GFLOP ratio', 'GPU', 'per-kernel latency', 'because'):
        assert unmeasured not in body
    assert f'torch {torch.__version__}' in body and 'Command: `' in body and 'Data: KITTI tracking' in body


def test_bench_tracker_variants_apply_on_top_of_the_configs_fast_path():
    """A variant changes only its own settings: the config's DENSE_ENGINE (mixed in the shipped
    configs; torchscript in a user's) stays."""
    from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file

    tool = load_tool('bench/bench_tracker')
    small, paper = (cfg_from_yaml_file(REPO / c) for c in (tool.SMALL_CONFIGS[0], tool.DEFAULT_CONFIGS[0]))
    cfg_from_list(['TEST.FAST_PATH.DENSE_ENGINE', 'torchscript'], paper)
    for name in ('fast', 'first:no_cache', 'fast-stack_branches'):   # the last: STACK_BRANCHES' isolated row
        overrides = tool.VARIANTS[name][1]
        opts = tool.config_options(small, **overrides)
        assert opts.dense_engine == 'mixed' and tool.config_options(paper, **overrides).dense_engine == 'torchscript'
        assert all(getattr(opts, key) == value for key, value in overrides.items())
    assert tool.config_options(small, **tool.VARIANTS['fast+ort_graphs'][1]).dense_engine == 'onnxruntime'


def test_bench_tracker_measure_runs_end_to_end_on_small_configs(kitti_root, monkeypatch):
    """The measure step on the small configs, one frame, the GEMM peaks stubbed (nothing is timed
    for a report here: this checks the plumbing of measure -> tabulate -> render)."""
    tool = load_tool('bench/bench_tracker')
    monkeypatch.setattr(tool, 'gemm_throughput',
                        lambda threads, dtypes: {(dt, t): 1e6 for dt in dtypes for t in threads})
    args = tool.parse_args(['--configs', 'cfgs/synthetic_models/pillartrack_small_car.yaml',
                            'cfgs/synthetic_models/smat_small_car.yaml', '--root', str(kitti_root),
                            '--threads', '1', '--frames', '1', '--warmup', '0', '--variants', 'reference', 'fast',
                            '--parity_pairs', '1', '--profile', '1', '--objects', '1', '3', '--batch_variants', 'fast',
                            '--batch_rounds', '2'])
    device = torch.device('cpu')
    threads = torch.get_num_threads()
    try:
        measured = tool.measure(args, device, list(args.variants))
    finally:
        torch.set_num_threads(threads)   # the tool sets its block's count; later tests keep the default
    entries = measured['blocks'][1]['entries']
    assert [(tool.short(e.config), e.variant) for e in entries] == [
        ('pillartrack_small_car', 'reference'), ('pillartrack_small_car', 'fast'),
        ('smat_small_car', 'reference'), ('smat_small_car', 'fast')]
    assert all(len(e.times) == 1 and sum(e.status.values()) == 1 for e in entries)
    assert set(measured['profiles']) == {'reference', 'fast'} and '| fast |' in measured['parity']
    body = tool.render(args, device, measured, tool.tabulate(args, device, list(args.variants), measured))
    assert '### 1 thread(s)' in body and 'pillartrack_small_car / smat_small_car' in body
    batches = measured['batches']   # the multi-object table: per config and N, one step's flops, 2 timed steps
    assert [(tool.short(e.config), e.variant, e.objects, len(e.times)) for e in batches['entries']] == [
        ('pillartrack_small_car', 'fast', 1, 2), ('pillartrack_small_car', 'fast', 3, 2),
        ('smat_small_car', 'fast', 1, 2), ('smat_small_car', 'fast', 3, 2)]
    one, three = (batches['gflops'][id(e)] for e in batches['entries'][:2])
    assert 2.5 < three / one < 3.5   # three pairs through the same network
    assert '### Many objects per scan (1 threads)' in body and '| pillartrack_small_car | 3 | fast |' in body


def test_bench_tracker_small_names_the_small_configs_and_refuses_configs_beside_it():
    tool = load_tool('bench/bench_tracker')
    assert tool.parse_args([]).configs == list(tool.DEFAULT_CONFIGS)
    assert tool.parse_args(['--small']).configs == list(tool.SMALL_CONFIGS)
    assert tool.parse_args(['--small']).objects == [1, 8, 32, 128] and tool.parse_args([]).objects == []
    with pytest.raises(SystemExit):   # the multi-object table runs the torch runner in the paper's template mode
        tool.parse_args(['--batch_variants', 'onnx'])
    from pcdet_sot.config import ROOT_DIR

    assert all((ROOT_DIR / c).is_file() for c in tool.SMALL_CONFIGS)
    with pytest.raises(SystemExit):
        tool.parse_args(['--small', '--configs', 'a.yaml', 'b.yaml'])
    assert tool.SMALL_SECTION != tool.SECTION


def test_bench_contention_times_a_fresh_tracker_process_and_names_its_section(kitti_root):
    module = load_tool('bench/bench_contention')
    assert module.SECTION.startswith('## ') and 'tools/bench/bench_contention.py' in module.SECTION
    assert module.publish is publish
    assert 0 < module.contention_run('2', None, 2) < 10_000   # a fresh process, the pcdet_sot default policy
    commands = module.wall_commands(2, REPO / 'output' / 'unused')
    for _, argv in commands:   # the user commands it times exist and take those flags
        assert (REPO / argv[0]).exists() and '--max_tracklets' in argv


def test_bench_gemm_times_both_engines_on_the_same_layer(monkeypatch):
    pytest.importorskip('onnxruntime', reason='bench_gemm needs the onnx extra (pip install -e ".[onnx]")')
    module = load_tool('bench/bench_gemm')
    assert module.SECTION.startswith('## ') and 'tools/bench/bench_gemm.py' in module.SECTION and module.publish is publish
    monkeypatch.setattr(module, 'SHAPES', ((3, 8, 16, 'small'), (40, 16, 8, 'tall')))
    threads = torch.get_num_threads()
    try:
        rows = module.measure(5)   # each row checks the ONNX Runtime output against torch's first
    finally:
        torch.set_num_threads(threads)   # measure runs on one thread: the later tests keep the default
    assert [r.split(' | ')[0] for r in rows] == ['| 3 x 8 -> 16', '| 40 x 16 -> 8']
    assert all(float(r.rstrip(' |').split(' | ')[-1].rstrip('x')) > 0 for r in rows)


def test_bench_fusion_times_each_graph_both_ways(monkeypatch, capsys, shared_data):
    module = load_tool('bench/bench_fusion')
    assert module.SECTION.startswith('## ') and 'tools/bench/bench_fusion.py' in module.SECTION and module.publish is publish
    monkeypatch.setattr(module, 'BATCHES', (1, 4))
    monkeypatch.setattr(module, 'PFN_ROWS', (module.pfn_product.BLOCK_ROWS,))
    threads = torch.get_num_threads()
    try:
        module.main(['--calls', '10'])
    finally:
        torch.set_num_threads(threads)   # the tool runs on one thread: the later tests keep the default
    table = capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith('| 1 |') or line.startswith('| 4 |')]
    assert len(rows) == 2 and 'not built' in rows[0] and 'not built' not in rows[1]   # no fused backbone of one map
    assert all(float(cell.rstrip('x')) > 0 for cell in rows[1].strip('| ').split(' | ')[1:])
    assert f'| {module.pfn_product.BLOCK_ROWS} x ' in table
    assert f'timed once, in `{module.FRAME_SECTION}`' in table   # the frame: one harness, cited
    assert module.FRAME_SECTION in BENCH_FILE.read_text()


def test_sections_show_paths_relative_to_the_repository_and_its_neighbours(tmp_path):
    assert display_path(REPO / 'data' / 'kitti_replay') == 'data/kitti_replay'
    assert display_path(REPO.parent / 'shared' / 'data' / 'kitti_tracking') == '../shared/data/kitti_tracking'
    assert display_path(REPO / 'cfgs' / '..' / 'docs') == 'docs'
    outside = Path('/') / 'opt' / 'elsewhere'
    assert display_path(outside) == str(outside) or REPO.parent == Path('/')


def test_a_footer_writes_the_paths_of_this_machine_relative_to_the_repository(monkeypatch):
    """A tool handed absolute paths (its data, its command line) writes none into docs/benchmarks.md."""
    kitti = REPO.parent / 'shared' / 'data' / 'kitti_tracking' / 'training'
    monkeypatch.setattr('sys.argv', [str(REPO / 'tools' / 'bench' / 'bench_replay.py'), '--kitti', str(kitti), '--write'])
    text = footer(f'`{REPO / "data" / "kitti_replay"}`, the labels of {kitti}; the repository {REPO}')
    assert str(REPO.parent) not in text or REPO.parent == Path('/'), text
    assert 'Data: `data/kitti_replay`, the labels of ../shared/data/kitti_tracking/training; the repository ..' in text
    assert 'python tools/bench/bench_replay.py --kitti ../shared/data/kitti_tracking/training --write`' in text


def test_bench_tracker_leaves_out_emulated_precisions_by_default(monkeypatch):
    """By default a variant whose precision this CPU would emulate is not run (bf16 on AVX2 takes
    ~10x the fp32 frame) and the section says which and why; named with --variants it runs."""
    tool = load_tool('bench/bench_tracker')
    monkeypatch.setattr(tool, 'emulated', lambda precision: 'emulated here' if precision == 'bf16' else None)
    args = tool.parse_args([])
    assert 'fast+bf16' not in args.variants and 'fast+int8' in args.variants and 'fast' in args.variants
    assert '`fast+bf16` (emulated here' in tool.left_out(args)
    named = tool.parse_args(['--variants', 'fast', 'fast+bf16'])
    assert named.variants == ['fast', 'fast+bf16'] and tool.left_out(named) == ''
    monkeypatch.setattr(tool, 'emulated', lambda precision: None)
    assert tool.parse_args([]).variants == list(tool.VARIANTS)
