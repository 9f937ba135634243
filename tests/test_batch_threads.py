"""TEST.FAST_PATH.BATCH_THREADS (pcdet_sot.inference.batch_threads)."""
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pcdet_sot.inference.batch_threads import MIN_CHUNK, BatchThreads, chunk_bounds
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch
from stand_in_net import car_box, car_scan

REPO = Path(__file__).resolve().parent.parent


def test_chunks_cover_the_batch_in_order_and_are_never_too_small():
    assert chunk_bounds(128, 2) == [(0, 64), (64, 128)]
    assert chunk_bounds(2 * MIN_CHUNK - 1, 2) == [(0, 2 * MIN_CHUNK - 1)]   # two chunks would be too small
    assert chunk_bounds(1, 4) == [(0, 1)]
    for num in (8, 9, 13, 31, 100):
        for threads in (2, 3, 8):
            bounds = chunk_bounds(num, threads)
            assert bounds[0][0] == 0 and bounds[-1][1] == num and len(bounds) <= threads
            assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))
            assert all(stop - start >= MIN_CHUNK for start, stop in bounds)


def test_workers_run_one_torch_thread_flush_denormals_and_leave_other_threads_alone():
    callers = torch.get_num_threads()
    tiny = torch.tensor([2 ** 20], dtype=torch.int32).view(torch.float32)   # a float32 denormal, by its bits
    flushing = float(tiny * 1.0) == 0.0   # an earlier runner of this process may have turned it on
    torch.set_flush_denormal(False)       # threads start with their creator's mode: off, here
    pool = BatchThreads(2, flush_denormal=True)

    def probe(start, stop):
        return start, torch.get_num_threads(), float(tiny * 1.0), threading.current_thread().name

    try:
        results = pool.map(probe, 2 * MIN_CHUNK)
        assert [r[0] for r in results] == [0, MIN_CHUNK]
        assert all(r[1] == 1 for r in results)
        assert all(r[2] == 0.0 for r in results)          # flushed in the worker
        assert all(r[3].startswith('pcdet_sot-batch') for r in results)
        later = []
        thread = threading.Thread(target=lambda: later.append(torch.get_num_threads()))
        thread.start()
        thread.join()
        assert later == [callers] and torch.get_num_threads() == callers
    finally:
        pool.close()
    no_flush = BatchThreads(2, flush_denormal=False)
    try:
        assert all(r[2] > 0 for r in no_flush.map(probe, 2 * MIN_CHUNK))
    finally:
        no_flush.close()
        torch.set_flush_denormal(flushing)


def test_a_chunk_that_maps_again_runs_inline_and_errors_wait_for_every_chunk():
    pool = BatchThreads(2, flush_denormal=False)
    finished = []

    def inner(start, stop):
        return stop - start

    def outer(start, stop):
        return pool.map(inner, stop - start)   # from a worker: no new chunks (no deadlock)

    def failing(start, stop):
        if start == 0:
            raise RuntimeError('chunk 0 failed')
        time.sleep(0.2)
        finished.append(start)

    try:
        assert pool.map(outer, 4 * MIN_CHUNK) == [[2 * MIN_CHUNK], [2 * MIN_CHUNK]]
        with pytest.raises(RuntimeError, match='chunk 0 failed'):
            pool.map(failing, 2 * MIN_CHUNK)
        assert finished == [MIN_CHUNK]
    finally:
        pool.close()


def test_options_validate_batch_threads():
    assert FastPathOptions.from_config({'FAST_PATH': {'BATCH_THREADS': 3}}).batch_threads == 3
    assert FastPathOptions.reference().batch_threads == 1
    for bad in (-1, True, 1.5, '2'):
        with pytest.raises(ValueError, match='BATCH_THREADS must be an integer >= 0'):
            FastPathOptions(batch_threads=bad)
    model = torch.nn.Linear(2, 2)
    assert TorchRunner(model, FastPathOptions(batch_threads=1)).batch_threads is None
    assert TorchRunner(model, FastPathOptions(batch_threads=3)).batch_threads.threads == 3
    default = TorchRunner(model, FastPathOptions()).batch_threads
    assert (default.threads if default else 1) == torch.get_num_threads()


def _scene(count):
    """A scan of ``count`` cars in a row and their boxes."""
    centres = [np.array([6.0 + 4.5 * i, (-1) ** i * 3.0, -0.8]) for i in range(count)]
    scan = np.concatenate([car_scan(c, seed=i) for i, c in enumerate(centres)]).astype(np.float32)
    return scan, [car_box(c) for c in centres]


def _track(runner, model, processor, count=9, steps=3):
    scan, boxes = _scene(count)
    trackers = [OnlineTracker(model, processor, runner=runner) for _ in range(count)]
    for t, box in zip(trackers, boxes):
        t.init(scan, box)
    return np.stack([np.stack(track_batch(trackers, [scan] * count)) for _ in range(steps)])


def test_track_batch_in_chunk_threads_gives_the_boxes_of_one_call(small_car_network):
    model, processor = small_car_network
    one = _track(TorchRunner(model, FastPathOptions(batch_threads=1)), model, processor)   # one chunk
    many = _track(TorchRunner(model, FastPathOptions(batch_threads=2)), model, processor)  # chunks of 4 and 5
    assert np.abs(np.diff(one[-1, :, 0])).min() > 1.0   # every tracker on its own car: swapped rows would show
    np.testing.assert_allclose(many, one, atol=1e-4)


def test_predict_in_chunk_threads_keeps_the_order_of_samples_and_cache_entries(small_car_network):
    model, processor = small_car_network
    scan, boxes = _scene(9)
    trackers = [OnlineTracker(model, processor, runner=TorchRunner(model, FastPathOptions(batch_threads=1)))
                for _ in boxes]
    for t, box in zip(trackers, boxes):
        t.init(scan, box)
    samples = [t.prepare(scan) for t in trackers]
    keys = [('template', i) for i in range(len(samples))]
    serial = trackers[0].runner.predict(samples, keys, [None] * len(samples))
    chunked = TorchRunner(model, FastPathOptions(batch_threads=2)).predict(samples, keys, [None] * len(samples))
    for a, b in zip(serial[:3], chunked[:3]):
        np.testing.assert_allclose(b, a, atol=1e-4)
    assert [entry[0] for entry in chunked[3]] == keys
    for a, b in zip(serial[3], chunked[3]):
        for level_a, level_b in zip(a[1], b[1]):
            torch.testing.assert_close(level_b, level_a, atol=1e-4, rtol=1e-4)


def test_chunk_threads_run_a_shared_graph_at_once(small_car_network):
    """The graphs' lock guards the lookup and the build, not the run: two chunk threads calling one
    built graph are inside it together (held during the run, the second waits on the lock while the
    first waits for it at the barrier, and the barrier breaks: the 1.5x slower 128-object step that
    tools/bench/bench_commits.py measured against 719f24b)."""
    import threading

    from pcdet_sot.inference.graphs import DenseGraphs

    model, _ = small_car_network
    graphs = DenseGraphs(model, 'cpu')
    scatter = model.map_to_bev
    branch = {'spatial_features': torch.zeros(2, scatter.num_bev_features, scatter.ny, scatter.nx)}
    with torch.inference_mode():
        graphs.backbone(model.backbone_2d, dict(branch))
    assert len(graphs.graphs) == 1
    together = threading.Barrier(2, timeout=10)

    def meeting(graph):
        def run(*args):
            together.wait()
            return graph(*args)
        return run

    key = next(iter(graphs.graphs))
    graphs.graphs[key] = meeting(graphs.graphs[key])
    errors = []

    def call():
        try:
            with torch.inference_mode():
                graphs.backbone(model.backbone_2d, dict(branch))
        except threading.BrokenBarrierError as error:
            errors.append(error)

    threads = [threading.Thread(target=call) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, 'the second chunk thread waited for the first one to leave the graph'
