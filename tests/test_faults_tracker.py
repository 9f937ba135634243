"""Faults of the online tracker API: unbounded template memory, a failed init, scans with the
wrong column count or with NaN / inf values (issue 15, items 2 and 7)."""
import logging
from collections import deque

import numpy as np
import pytest

from pcdet_sot.tracking.online_tracker import TEMPLATE_MODES, OnlineTracker, track_batch
from stand_in_net import CentroidNet, car_box, car_scan, toy_processor


@pytest.fixture(scope='module')
def processor():
    return toy_processor()


def held_crops(tracker):
    """How many point crops (2-D arrays) the tracker's own state holds, whatever its containers."""
    def count(value):
        if isinstance(value, np.ndarray):
            return int(value.ndim == 2)
        if isinstance(value, (list, tuple, deque)):
            return sum(count(v) for v in value)
        return 0
    skip = {'model', 'processor', 'runner', 'motion'}
    return sum(count(v) for k, v in vars(tracker).items() if k not in skip)


@pytest.mark.fault('fallback')
def test_kept_crops_stay_constant_over_3000_scans(processor):
    """Bad input: an endless run (3000 scans of an object that is always seen).
    Expected: every template mode holds a constant number of crops: the first and the one latest
    (``first``: only the first), mode ``all`` at most ``max_templates``; the template it stacks
    is the first crop and the latest ones."""
    net = CentroidNet()
    trackers = [OnlineTracker(net, processor, mode, max_templates=4) for mode in TEMPLATE_MODES]
    centre = np.array([10.0, 5.0, -0.8])
    scans = [car_scan(centre, n=60, seed=k) for k in range(7)]
    for t in trackers:
        t.init(scans[0], car_box(centre))
    counts = []
    for k in range(1, 3001):
        track_batch(trackers, [scans[k % 7]] * len(trackers))
        if k in (10, 3000):
            counts.append([held_crops(t) for t in trackers])
    expected = {'first': 1, 'previous': 2, 'first_and_previous': 2, 'all': 4}
    assert counts[0] == counts[1] == [expected[m] for m in TEMPLATE_MODES]
    every = trackers[TEMPLATE_MODES.index('all')]
    assert every.template_key() == (0, 2998, 2999, 3000)
    assert all(t.last_status == 'ok' for t in trackers)


@pytest.mark.fault('error')
def test_max_templates_is_checked(processor):
    """Bad input: ``max_templates`` 1 or a float. Expected: a ValueError naming TEST.MAX_TEMPLATES."""
    for bad in (1, 3.5):
        with pytest.raises(ValueError, match='TEST.MAX_TEMPLATES'):
            OnlineTracker(CentroidNet(), processor, 'all', max_templates=bad)


def _state(tracker):
    return (tracker.prev_box.copy(), tracker.size.copy(), tracker.template_key(),
            tracker.template_points().copy(), tracker.last_status, tracker.motion.velocity.copy())


@pytest.mark.fault('error')
@pytest.mark.parametrize('bad', ['negative_size', 'five_columns'])
def test_failed_init_leaves_the_tracker_as_it_was(processor, bad):
    """Bad input: ``init`` with a box of negative size, or a scan with 5 columns.
    Expected: a ValueError; a fresh tracker still says "call init first" on ``track``; a used
    tracker keeps its box, size, templates, status and motion state and tracks on as before."""
    start = np.array([10.0, 5.0, -0.8])
    points, box = car_scan(start), car_box(start)
    if bad == 'negative_size':
        box = box.copy()
        box[3] = -4.0
    else:
        points = np.c_[points, np.zeros(len(points), np.float32)]
    fresh = OnlineTracker(CentroidNet(), processor)
    with pytest.raises(ValueError):
        fresh.init(points, box)
    with pytest.raises(RuntimeError, match='init'):
        fresh.track(car_scan(start))

    used, twin = (OnlineTracker(CentroidNet(), processor, 'first_and_previous', motion_model='constant_velocity')
                  for _ in range(2))
    for t in (used, twin):
        t.init(car_scan(start), car_box(start))
        for k in range(1, 4):
            t.track(car_scan(start + [0.5 * k, 0, 0], seed=k))
    before = _state(used)
    with pytest.raises(ValueError):
        used.init(points, box)
    for a, b in zip(_state(used), before):
        np.testing.assert_array_equal(a, b)
    nxt = car_scan(start + [2.0, 0, 0], seed=9)
    np.testing.assert_array_equal(used.track(nxt), twin.track(nxt))


@pytest.mark.fault('error')
@pytest.mark.parametrize('columns', [3, 5])
def test_wrong_column_count_names_the_expected_columns(processor, columns):
    """Bad input: scans with 3 or 5 columns for a config with NUM_POINT_FEATURES 4.
    Expected: init and track raise a ValueError naming the 4 expected columns and the config key,
    not an error from deep inside the pillarizer."""
    start = np.array([10.0, 5.0, -0.8])
    good = car_scan(start)
    bad = np.c_[good, np.ones(len(good), np.float32)] if columns == 5 else good[:, :3]
    message = r'\(N, 4\): \[x, y, z, intensity\].*NUM_POINT_FEATURES = 4.*got shape \(400, %d\)' % columns
    net = CentroidNet()
    tracker = OnlineTracker(net, processor)
    with pytest.raises(ValueError, match=message):
        tracker.init(bad, car_box(start))
    tracker.init(good, car_box(start))
    with pytest.raises(ValueError, match=message):
        tracker.track(bad)
    other = OnlineTracker(net, processor)
    other.init(good, car_box(start))
    with pytest.raises(ValueError, match=message):  # no tracker of a batch moves when one scan is bad
        track_batch([tracker, other], [good, bad])
    assert tracker.template_key() == other.template_key() == (0,)


@pytest.mark.fault('fallback')
@pytest.mark.parametrize('column', [0, 1, 2, 3])
def test_non_finite_values_are_dropped_and_counted_in_every_column(processor, column, caplog):
    """Bad input: NaN in 7 rows and +inf / -inf in 5 rows of one column (x, y, z or intensity),
    in the init scan and in a tracked scan. Expected: those rows are dropped, so the boxes and the
    templates equal those of a tracker given the clean scans; the tracker counts 12 per scan in
    ``last_dropped_points`` (24 in ``dropped_points``) and logs one warning."""
    start = np.array([10.0, 5.0, -0.8])
    scans = [car_scan(start, seed=0), car_scan(start + [0.6, 0.2, 0], seed=1)]
    rng = np.random.default_rng(column)
    dirty, clean = [], []
    for scan in scans:
        rows = rng.choice(len(scan), 12, replace=False)
        bad = scan.copy()
        bad[rows[:7], column] = np.nan
        bad[rows[7:], column] = [np.inf, -np.inf, np.inf, -np.inf, np.inf]
        dirty.append(bad)
        clean.append(np.delete(scan, rows, axis=0))
    a, b = OnlineTracker(CentroidNet(), processor), OnlineTracker(CentroidNet(), processor)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.tracking.online_tracker'):
        a.init(dirty[0], car_box(start))
        assert a.last_dropped_points == 12
        box_a = a.track(dirty[1])
    b.init(clean[0], car_box(start))
    box_b = b.track(clean[1])
    np.testing.assert_array_equal(box_a, box_b)
    assert a.last_status == b.last_status == 'ok'
    assert np.isfinite(a.template_points()).all()
    np.testing.assert_array_equal(a.template_points(), b.template_points())
    assert (a.last_dropped_points, a.dropped_points, b.dropped_points) == (12, 24, 0)
    assert sum('NaN or inf' in r.message for r in caplog.records) == 1
