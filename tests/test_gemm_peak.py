"""A share of the GEMM peak above 100 % stops a benchmark (tools/bench/gemm_peak.py percent_of_peak):
bench_tracker's per-frame table, its multi-object table (tracker_batch) and bench_speed's batch part."""
import types

import pytest
import torch

from tool_utils import load_tool

BENCH_TRACKER = load_tool('bench/bench_tracker')   # puts tools/bench on sys.path, as a run does
import gemm_peak  # noqa: E402
import tracker_batch  # noqa: E402


def test_a_share_above_100_percent_names_the_row_the_rate_the_peak_and_the_threads():
    assert gemm_peak.percent_of_peak('row', 46.0, 92.0, 1) == pytest.approx(50.0)
    assert gemm_peak.percent_of_peak('row', 92.0, 92.0, 1) == pytest.approx(100.0)
    with pytest.raises(gemm_peak.AbovePeak) as error:
        gemm_peak.percent_of_peak('pillartrack_car fast+ort_graphs', 130.0, 92.0, 1)
    message = str(error.value)
    for part in ('pillartrack_car fast+ort_graphs', '130.0 GFLOP/s on 1 thread(s)', '141 %',
                 'fp32 GEMM peak (92.0 GFLOP/s at 1 thread(s))'):
        assert part in message, message


def entry(config, variant, seconds, gflop):
    e = BENCH_TRACKER.Entry(config, variant, tracker=None, runner=None, flop_fn=None)
    e.times, e.stages = [seconds] * 3, [dict(network=seconds)] * 3
    return e, gflop


def block(rows, threads=1):
    entries = [e for e, _ in rows]
    gflops = {(e.config, e.variant): g for e, g in rows}
    gemm = {('float32', threads): 92.0, ('bfloat16', threads): 405.0, ('int8', threads): 757.0}
    return entries, gemm, gflops


def test_bench_tracker_stops_at_the_docs_141_percent_row():
    """The docs' 1-thread row: 9.91 GFLOP in 76.3 ms, 130 GFLOP/s against a 92 GFLOP/s fp32 peak."""
    car = 'cfgs/kitti_models/pillartrack_car.yaml'
    ok = [entry(car, 'reference', 0.1803, 10.05), entry(car, 'fast+bf16', 0.0814, 9.91)]
    entries, gemm, gflops = block(ok)
    table = BENCH_TRACKER.block_tables(entries, gemm, 1, gflops, torch.device('cpu'))[0]
    assert '| 61% |' in table and '| 30% |' in table   # bf16 against the bf16 peak, as published
    entries, gemm, gflops = block(ok + [entry(car, 'fast+ort_graphs', 0.0763, 9.91)])
    with pytest.raises(gemm_peak.AbovePeak, match=r'pillartrack_car fast\+ort_graphs: 129\.9 GFLOP/s on 1 thread'):
        BENCH_TRACKER.block_tables(entries, gemm, 1, gflops, torch.device('cpu'))


def test_bench_tracker_holds_a_bf16_row_against_the_bf16_peak_not_the_fp32_one():
    car = 'cfgs/kitti_models/pillartrack_car.yaml'
    entries, gemm, gflops = block([entry(car, 'reference', 0.2, 10.0), entry(car, 'fast+bf16', 0.05, 10.0)])
    table = BENCH_TRACKER.block_tables(entries, gemm, 1, gflops, torch.device('cpu'))[0]   # 200 GFLOP/s
    assert '| 200.0 | 49% |' in table   # 217 % of the fp32 peak, which would stop it
    entries, gemm, gflops = block([entry(car, 'reference', 0.2, 10.0), entry(car, 'fast+bf16', 0.02, 10.0)])
    with pytest.raises(gemm_peak.AbovePeak, match=r'bfloat16 GEMM peak \(405\.0 GFLOP/s'):
        BENCH_TRACKER.block_tables(entries, gemm, 1, gflops, torch.device('cpu'))


def test_the_multi_object_table_stops_above_the_peak_and_names_its_threads():
    rows = []
    for objects, seconds in ((8, 0.02), (32, 0.01)):
        e = tracker_batch.BatchEntry('cfgs/x/pillartrack_small_car.yaml', 'fast',
                                     [types.SimpleNamespace(runner=None)] * objects)
        e.times = [seconds] * 3
        rows.append(e)
    gflops = {id(rows[0]): 1.0, id(rows[1]): 3.0}   # 50 and 300 GFLOP/s
    short = BENCH_TRACKER.short
    assert '| 50.0 | 25% |' in tracker_batch.batch_table(rows[:1], gflops, 200.0, 2, short)
    with pytest.raises(gemm_peak.AbovePeak, match=r'pillartrack_small_car fast, 32 objects: 300\.0 GFLOP/s on 2 '
                                                   r'thread\(s\) is 150 % of the fp32 GEMM peak \(200\.0 GFLOP/s'):
        tracker_batch.batch_table(rows, gflops, 200.0, 2, short)


@pytest.mark.parametrize('today_gflop, onednn, match', [
    (0.5, 400.0, None),   # today 100 GFLOP/s: 50 % of the fp32 peak, 25 % of the oneDNN one
    (1.0, 400.0, None),   # 200 GFLOP/s: 100 %, not above
    (1.2, 400.0, r'4 objects, today: 240\.0 GFLOP/s on 2 thread\(s\) is 120 % of the fp32 GEMM peak \(200\.0'),
    (0.5, 80.0, r'4 objects, today: 100\.0 GFLOP/s on 2 thread\(s\) is 125 % of the oneDNN fp32 GEMM peak \(80\.0'),
])
def test_bench_speed_batch_part_stops_above_either_peak(monkeypatch, today_gflop, onednn, match):
    """bench_speed's batch part on stubbed children: 5 ms per step on every path, a 200 GFLOP/s
    fp32 peak at 2 threads and ``onednn`` for the oneDNN one."""
    tool = load_tool('bench/bench_speed')

    def child(code, argv, what, env=None):
        path = argv[0]
        out = dict(STEP_MS=5.0, GFLOP=today_gflop if path == 'today' else 0.5)
        if path == 'one_chunk':
            out.update(DENSE_MS=2.0, DENSE_GFLOP=0.2)
        return out
    monkeypatch.setattr(tool, 'run_child', child)
    monkeypatch.setattr(tool, 'gemm_throughput', lambda threads, dtypes: {(dt, 2): 200.0 for dt in dtypes})
    monkeypatch.setattr(tool, 'onednn_fp32_throughput', lambda threads: onednn)
    monkeypatch.setattr(tool, 'real_scan', lambda cfg: (None, [None] * 3, None))
    monkeypatch.setattr(tool, 'load_stamp', lambda: 'stubbed')
    args = types.SimpleNamespace(objects=[4], batch_repeats=1, batch_rounds=2)
    threads = torch.get_num_threads()
    try:
        if match is None:
            row = next(line for line in tool.batch_part(args).splitlines() if line.startswith('| 4 |'))
            cells = row.strip('| ').split(' | ')
            shares = [cells[i] for i in (5, 7, 13, 14, 19)]   # one chunk, dense, today, today of oneDNN's, ORT
            assert shares == ['50 %', '50 %', f'{100 * today_gflop:.0f} %', f'{50 * today_gflop:.0f} %', '50 %'], row
        else:
            with pytest.raises(gemm_peak.AbovePeak, match=match):
                tool.batch_part(args)
    finally:
        torch.set_num_threads(threads)   # batch_part sets 2 threads; later tests keep the default
