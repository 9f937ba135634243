"""ScanIndex and ScanWindow: crops of one indexed scan, or of the rows of a window of it, are the
whole-scan crops, row for row (issue 18, many objects per scan; one pass over the scan per step)."""
from pathlib import Path

import numpy as np
import pytest
import torch

from pcdet_sot.datasets.processor import crop as crop_module
from pcdet_sot.datasets.processor.crop import (EDGE_MARGIN, ScanIndex, ScanWindow, crop_axis_aligned, crop_search,
                                              crop_template, search_window)
from pcdet_sot.tracking import online_tracker
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

from stand_in_net import CentroidNet, car_box, car_scan, toy_processor

SCAN = Path(__file__).resolve().parents[2] / 'shared/data/kitti_tracking/training/velodyne/0000/000000.bin'
PCR = np.array([-3.2, -3.2, -3.0, 3.2, 3.2, 1.0])


def dirty_scan(seed=0, n=20000):
    """Points on a 0.5 m lattice (many exactly on 1 m cell edges), random ones, and rows with a
    NaN or inf in x, y, z or intensity."""
    rng = np.random.default_rng(seed)
    lattice = np.stack(np.meshgrid(np.arange(-10, 10, 0.5), np.arange(-10, 10, 0.5)), -1).reshape(-1, 2)
    points = np.concatenate([np.c_[lattice, np.zeros(len(lattice)), np.ones(len(lattice))],
                             np.c_[rng.uniform(-30, 30, (n, 2)), rng.uniform(-2, 2, n), rng.uniform(0, 1, n)]])
    points = points.astype(np.float32)
    rows = rng.choice(len(points), 40, replace=False)
    for k, r in enumerate(rows):
        points[r, k % 4] = [np.nan, np.inf, -np.inf][k % 3]
    return points


def windows(rng, count):
    for _ in range(count):
        centre = rng.uniform(-40, 40, 2)
        half = rng.uniform(0.1, 6.0, 2)
        yield (np.r_[-half, -2.0], np.r_[half, 1.0], np.r_[centre, 0.0])
    yield np.array([-3.0, -3.0, -np.inf]), np.array([3.0, 3.0, np.inf]), np.zeros(3)   # unbounded z
    yield np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]), np.array([500.0, 0.0, 0.0])   # off the grid
    yield np.array([-np.inf, -np.inf, -np.inf]), np.array([np.inf, np.inf, np.inf]), np.zeros(3)   # everything
    yield np.array([-0.5, -0.5, -5.0]), np.array([0.5, 0.5, 5.0]), np.array([1.0, 2.0, 0.0])   # edges on the lattice


@pytest.mark.parametrize('cell', [1.0, 0.5, 3.0])
def test_indexed_crops_are_the_whole_scan_crops(cell):
    points = dirty_scan()
    index = ScanIndex(points, cell=cell)
    rng = np.random.default_rng(1)
    for lo, hi, shift in windows(rng, 200):
        expected = crop_axis_aligned(points, lo, hi, shift)
        np.testing.assert_array_equal(crop_axis_aligned(index, lo, hi, shift), expected)


@pytest.mark.skipif(not SCAN.exists(), reason=f'needs the real KITTI scan {SCAN} (../shared/data)')
def test_indexed_search_and_template_crops_of_the_real_scan():
    points = np.fromfile(SCAN, dtype=np.float32).reshape(-1, 4)
    index = ScanIndex(points)
    rng = np.random.default_rng(2)
    for _ in range(100):
        centre = np.r_[rng.uniform(-40, 40, 2), rng.uniform(-2, 0)]
        box = np.r_[centre, rng.uniform(0.5, 5, 3), rng.uniform(-np.pi, np.pi)]
        np.testing.assert_array_equal(crop_search(index, centre, PCR), crop_search(points, centre, PCR))
        np.testing.assert_array_equal(crop_template(index, box, 1.25, 0.1), crop_template(points, box, 1.25, 0.1))


def test_scan_index_grid_and_errors():
    far = np.array([[0, 0, 0, 1], [1e6, 3, 0, 1]], dtype=np.float32)
    index = ScanIndex(far, cell=1.0)
    assert max(index.shape) <= crop_module.MAX_CELLS_PER_AXIS + 1 and index.cell > 1.0
    np.testing.assert_array_equal(crop_axis_aligned(index, [-1, -1, -1], [1, 1, 1]), far[:1])
    empty = ScanIndex(np.full((3, 4), np.nan, dtype=np.float32))   # no finite row: one cell, the rest bucket
    assert empty.shape == (1, 1) and len(crop_axis_aligned(empty, [-1, -1, -1], [1, 1, 1])) == 0
    with pytest.raises(ValueError, match=r'points must be \(N, C>=3\)'):
        ScanIndex(np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match='cell must be > 0'):
        ScanIndex(far, cell=0)


def test_track_batch_indexes_a_shared_scan_and_tracks_as_without(monkeypatch):
    built = []
    monkeypatch.setattr(online_tracker, 'ScanIndex', lambda p: built.append(len(p)) or ScanIndex(p))
    net, processor = CentroidNet(), toy_processor()
    centres = [np.array([12.0 + 3 * i, 3.0, -0.8]) for i in range(5)]
    boxes, default = {}, online_tracker.INDEX_MIN_TRACKERS
    assert len(centres) >= default
    for threshold in (default, 100):
        monkeypatch.setattr(online_tracker, 'INDEX_MIN_TRACKERS', threshold)
        torch.manual_seed(0)
        trackers = [OnlineTracker(net, processor) for _ in centres]
        scan = np.concatenate([car_scan(c) for c in centres])
        for t, c in zip(trackers, centres):
            t.init(scan, car_box(c))
        out = []
        for step in range(3):
            scan = np.concatenate([car_scan(c + [0.3 * step, 0, 0]) for c in centres])
            out.append(track_batch(trackers, [scan] * len(trackers)))
        boxes[threshold] = np.array(out)
    assert len(built) == 3   # one index per step with the default threshold, none with 100
    np.testing.assert_array_equal(boxes[default], boxes[100])


@pytest.mark.parametrize('indexed', [False, True])
def test_window_crops_are_the_whole_scan_crops_inside_the_window_and_beyond(indexed):
    points = dirty_scan()
    scan = ScanIndex(points) if indexed else points
    rng = np.random.default_rng(3)
    inside = beyond = first_crops = 0
    for _ in range(40):
        lo = np.r_[rng.uniform(-25, 5, 2), -1.5]
        window = ScanWindow(scan, lo, lo + np.r_[rng.uniform(1, 20, 2), 3.0])
        assert np.isfinite(points[window.rows, :3]).all() and np.all(np.diff(window.rows) > 0)   # scan order
        for crop_lo, crop_hi, shift in windows(rng, 20):
            crop_lo, crop_hi = crop_lo / 4, crop_hi / 4
            shift = np.r_[rng.uniform(window.lo[:2] - 1, window.hi[:2] + 1), 0.0]
            contained = np.all(crop_lo + shift > window.lo) and np.all(crop_hi + shift < window.hi)
            inside, beyond = inside + contained, beyond + (not contained)
            np.testing.assert_array_equal(crop_axis_aligned(window, crop_lo, crop_hi, shift),
                                          crop_axis_aligned(points, crop_lo, crop_hi, shift))
            shift[2] = rng.uniform(-0.2, 0.2)
            if np.all(crop_lo + shift - EDGE_MARGIN >= window.lo) and np.all(crop_hi + shift + EDGE_MARGIN <= window.hi):
                made = ScanWindow(scan, window.lo, window.hi, (crop_lo, crop_hi, shift))   # with the rows
                np.testing.assert_array_equal(made.rows, window.rows)
                np.testing.assert_array_equal(made.first_crop, crop_axis_aligned(points, crop_lo, crop_hi, shift))
                first_crops += len(made.first_crop) > 0
    assert inside > 50 and beyond > 50   # both the window's rows and the whole scan were cropped
    assert first_crops > 50


def test_a_tracker_step_passes_over_the_whole_scan_once(monkeypatch):
    passes = []
    for name in ('_rows_in_window', '_crop_rows', '_box_rows'):
        kernel = getattr(crop_module, name)
        monkeypatch.setattr(crop_module, name, lambda points, rows, *a, k=kernel: (
            passes.append(rows is None), k(points, rows, *a))[1])
    net, processor = CentroidNet(), toy_processor()
    centre = np.array([12.0, 3.0, -0.8])
    tracker = OnlineTracker(net, processor)
    torch.manual_seed(0)
    background = np.c_[np.random.uniform(-40, 40, (5000, 2)), np.random.uniform(-2, 1, (5000, 2))].astype(np.float32)
    tracker.init(np.concatenate([car_scan(centre), background]), car_box(centre))
    passes.clear()
    for step in range(3):
        tracker.track(np.concatenate([car_scan(centre + [0.2 * step, 0, 0]), background]))
        assert tracker.last_status == 'ok' and len(tracker._later[-1][1]) > 0   # a new template was cropped
    assert passes.count(True) == 3 and len(passes) == 6   # per step: the window with the search crop, then the template


@pytest.mark.skipif(not SCAN.exists(), reason=f'needs the real KITTI scan {SCAN} (../shared/data)')
def test_search_windows_of_the_real_scan_give_its_search_and_template_crops():
    points = np.fromfile(SCAN, dtype=np.float32).reshape(-1, 4)
    index = ScanIndex(points)
    rng = np.random.default_rng(4)
    for _ in range(100):
        centre = np.r_[rng.uniform(-40, 40, 2), rng.uniform(-2, 0)]
        size = rng.uniform(0.5, 5, 3)
        window = search_window(points, centre, PCR, crop_module.precut_half(size * 1.25 + 0.1))
        np.testing.assert_array_equal(crop_search(window, centre, PCR), crop_search(points, centre, PCR))
        np.testing.assert_array_equal(window.first_crop, crop_search(points, centre, PCR))   # made with the rows
        indexed = search_window(index, centre, PCR, crop_module.precut_half(size * 1.25 + 0.1))
        np.testing.assert_array_equal(indexed.rows, window.rows)
        np.testing.assert_array_equal(indexed.first_crop, window.first_crop)
        box = np.r_[centre + np.r_[rng.uniform(-3.2, 3.2, 2), 0.0], size, rng.uniform(-np.pi, np.pi)]
        np.testing.assert_array_equal(crop_template(window, box, 1.25, 0.1), crop_template(points, box, 1.25, 0.1))


def test_a_window_refuses_a_first_crop_outside_it():
    points = np.zeros((10, 4), np.float32)
    with pytest.raises(ValueError, match='first crop .* does not lie inside the window'):
        ScanWindow(points, [0, 0, 0], [1, 1, 1], ([0, 0, 0], [2, 1, 1], [0, 0, 0]))
    assert ScanWindow(points, [0, 0, 0], [1, 1, 1]).first_crop is None
