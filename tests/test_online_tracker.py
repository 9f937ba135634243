import numpy as np
import pytest

from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.tracking.online_tracker import TEMPLATE_MODES, OnlineTracker, track_batch
from stand_in_net import SIZE, CentroidNet, car_box, car_scan, toy_processor


@pytest.fixture(scope='module')
def processor():
    return toy_processor()


def test_follows_the_object_and_keeps_the_first_size(processor):
    net = CentroidNet()
    tracker = OnlineTracker(net, processor, 'first_and_previous')
    start = np.array([10.0, 5.0, -0.8])
    tracker.init(car_scan(start), car_box(start))
    for k in range(1, 6):
        centre = start + np.array([0.8, -0.4, 0.0]) * k
        box = tracker.track(car_scan(centre, seed=k))
        assert tracker.last_status == 'ok'
        np.testing.assert_allclose(box[:3], centre, atol=0.12)
        np.testing.assert_allclose(box[3:6], SIZE)  # the network's size (1, 1, 1) is ignored
        assert box[6] == pytest.approx(0.3)
    assert net.calls == 5


def test_the_box_takes_the_network_heading(processor):
    """The stand-in network turns the reference heading by 0.1 rad per scan: the tracker's box
    takes that heading (and searches with it next time), a fallback frame keeps the last one."""
    net = CentroidNet(turn=0.1)
    tracker = OnlineTracker(net, processor, 'first')
    start = np.array([10.0, 5.0, -0.8])
    tracker.init(car_scan(start), car_box(start, heading=0.3))
    for k in range(1, 4):
        box = tracker.track(car_scan(start, seed=k))
        assert tracker.last_status == 'ok' and box[6] == pytest.approx(0.3 + 0.1 * k)
    box = tracker.track(car_scan(start + [10.0, 0, 0]))
    assert tracker.last_status == 'empty_search' and box[6] == pytest.approx(0.6)


def test_fallbacks_keep_the_previous_box(processor):
    net = CentroidNet()
    tracker = OnlineTracker(net, processor, 'first')
    start = np.array([0.0, 0.0, -0.8])
    first = tracker.init(car_scan(start), car_box(start))
    # the only points are 10 m away: outside the +-3.2 m search area
    box = tracker.track(car_scan(start + [10.0, 0, 0]))
    assert tracker.last_status == 'empty_search' and net.calls == 0
    np.testing.assert_array_equal(box, first)
    box = tracker.track(np.zeros((0, 4), np.float32))
    assert tracker.last_status == 'empty_search'

    quiet = CentroidNet(foreground=False)
    tracker = OnlineTracker(quiet, processor, 'first')
    tracker.init(car_scan(start), car_box(start))
    box = tracker.track(car_scan(start + [1.0, 0, 0]))
    assert tracker.last_status == 'no_foreground' and quiet.calls == 1
    np.testing.assert_array_equal(box, first)


def test_empty_first_template(processor):
    net = CentroidNet()
    tracker = OnlineTracker(net, processor, 'first')
    tracker.init(car_scan(np.array([20.0, 0, 0])), car_box(np.array([0.0, 0.0, -0.8])))
    box = tracker.track(car_scan(np.array([0.5, 0, -0.8])))
    assert tracker.last_status == 'empty_template' and net.calls == 0
    np.testing.assert_allclose(box[:3], [0, 0, -0.8])


def test_template_modes(processor):
    """Frame k holds 100 * (k + 1) points in the box: the template sizes tell the mode
    (points fill 80 % of the box, so a prediction a few cm off still crops all of them)."""
    centres = [np.array([0.3 * k, 0.0, -0.8]) for k in range(4)]
    scans = [car_scan(c, n=100 * (k + 1), seed=k, fill=0.8) for k, c in enumerate(centres)]
    seen = {}
    for mode in TEMPLATE_MODES:
        net = CentroidNet()
        tracker = OnlineTracker(net, processor, mode)
        tracker.init(scans[0], car_box(centres[0]))
        for scan in scans[1:]:
            tracker.track(scan)
        seen[mode] = [t[0] for t in net.template_points]
    assert seen['first'] == [100, 100, 100]
    assert seen['previous'] == [100, 200, 300]
    assert seen['first_and_previous'] == [100, 300, 400]
    assert seen['all'] == [100, 300, 600]


def test_track_batch_equals_one_by_one(processor):
    starts = [np.array([0.0, 0.0, -0.8]), np.array([30.0, -4.0, -0.8]), np.array([-8.0, 12.0, -0.8])]
    nets = [CentroidNet(), CentroidNet()]
    single = [OnlineTracker(nets[0], processor) for _ in starts]
    one_call = TorchRunner(nets[1], FastPathOptions(batch_threads=1))   # the calls are counted: no chunks
    batched = [OnlineTracker(nets[1], processor, runner=one_call) for _ in starts]
    scan0 = np.concatenate([car_scan(s, seed=i) for i, s in enumerate(starts)])
    for t_single, t_batched, s in zip(single, batched, starts):
        t_single.init(scan0, car_box(s))
        t_batched.init(scan0, car_box(s))
    for k in range(1, 4):
        scan = np.concatenate([car_scan(s + [0.5 * k, 0.2 * k, 0], seed=10 * k + i) for i, s in enumerate(starts)])
        one = [t.track(scan) for t in single]
        many = track_batch(batched, [scan] * len(batched))
        np.testing.assert_allclose(np.stack(one), np.stack(many), atol=1e-5)
    assert nets[0].calls == 9 and nets[1].calls == 3


def test_bad_use_raises(processor):
    with pytest.raises(ValueError, match='first_and_previous'):
        OnlineTracker(CentroidNet(), processor, 'last')
    tracker = OnlineTracker(CentroidNet(), processor)
    with pytest.raises(RuntimeError, match='init'):
        tracker.track(car_scan(np.zeros(3)))
    with pytest.raises(ValueError, match='7 finite values'):
        tracker.init(car_scan(np.zeros(3)), [0, 0, 0, 1, 1, np.nan, 0])
    with pytest.raises(ValueError, match='share one model'):
        a, b = OnlineTracker(CentroidNet(), processor), OnlineTracker(CentroidNet(), processor)
        track_batch([a, b], [None, None])


def test_constant_velocity_motion_model_centres_the_search_and_coasts(processor):
    """The object moves 3 m per scan, so its box reaches past the +-3.2 m search area around the
    previous box. Searching there (``none``) sees a cut-off object and lags behind it; the
    constant-velocity guess re-centres the search after a few scans. Through an
    empty scan the box coasts at the estimated velocity."""
    step = np.array([0.0, 3.0, 0.0])
    start = np.array([0.0, 0.0, -0.8])
    lagging = OnlineTracker(CentroidNet(), processor, 'first')
    kept = OnlineTracker(CentroidNet(), processor, 'first', motion_model='constant_velocity')
    for tracker in (lagging, kept):
        tracker.init(car_scan(start, heading=0.0), car_box(start, heading=0.0))
    errors = {'lagging': [], 'kept': []}
    for k in range(1, 9):
        centre = start + step * k
        scan = car_scan(centre, heading=0.0, seed=k)
        guess = kept.prev_box[:2] + kept.motion.velocity
        np.testing.assert_allclose(kept.search_center()[:2], guess)
        for name, tracker in (('lagging', lagging), ('kept', kept)):
            errors[name].append(np.linalg.norm(tracker.track(scan)[:2] - centre[:2]))
    assert max(errors['kept'][-3:]) < 0.12 and kept.last_status == 'ok'
    assert min(errors['lagging'][-3:]) > 0.5
    velocity = kept.motion.velocity.copy()
    np.testing.assert_allclose(velocity, step[:2], atol=0.15)
    before = kept.prev_box.copy()
    coasted = kept.track(np.zeros((0, 4), np.float32))
    assert kept.last_status == 'empty_search'
    np.testing.assert_allclose(coasted[:2], before[:2] + velocity)
    np.testing.assert_allclose(coasted[2:], before[2:])


def test_unknown_motion_model(processor):
    with pytest.raises(ValueError, match="unknown motion model 'kalman'; valid: none, constant_velocity"):
        OnlineTracker(CentroidNet(), processor, motion_model='kalman')


def test_constant_velocity_smoothing_range():
    from pcdet_sot.tracking.motion import ConstantVelocity
    with pytest.raises(ValueError, match='smoothing must be in'):
        ConstantVelocity(smoothing=1.0)


def test_finite_rows_at_the_float32_limit_are_kept():
    from pcdet_sot.tracking.online_tracker import clean_points

    big = np.finfo(np.float32).max
    points = np.array([[big, big, big, big], [big, big, big, big], [1.0, 2.0, 3.0, 0.5]], dtype=np.float32)
    kept, dropped = clean_points(points, 4)
    assert dropped == 0 and kept.shape == (3, 4)
    points[1, 2] = np.inf
    points[2, 0] = -np.inf
    kept, dropped = clean_points(points, 4)
    assert dropped == 2
    np.testing.assert_array_equal(kept, points[:1])


def moving_scans(count, step=0.3, n=120):
    centres = [np.array([step * k, 0.0, -0.8]) for k in range(count)]
    return centres, [car_scan(c, n=n, seed=k, fill=0.8) for k, c in enumerate(centres)]


@pytest.mark.parametrize('max_templates, kept', [(None, 16), (3, 3), (2, 2)])
def test_mode_all_stacks_the_first_crop_and_the_latest_ones_up_to_max_templates(processor, max_templates, kept):
    centres, scans = moving_scans(20)
    kwargs = {} if max_templates is None else {'max_templates': max_templates}
    tracker = OnlineTracker(CentroidNet(), processor, 'all', **kwargs)
    tracker.init(scans[0], car_box(centres[0]))
    assert tracker.template_key() == (0,)
    for scan in scans[1:]:
        tracker.track(scan)
    assert tracker.template_key() == (0,) + tuple(range(20 - kept + 1, 20))   # crop ids 1, 2, ... per frame


def test_crop_ids_and_the_template_key_of_first_and_previous(processor):
    centres, scans = moving_scans(3)
    tracker = OnlineTracker(CentroidNet(), processor)
    tracker.init(scans[0], car_box(centres[0]))
    assert tracker.template_key() == (0,)
    tracker.track(scans[1])
    assert tracker.template_key() == (0, 1)
    tracker.track(scans[2])
    assert tracker.template_key() == (0, 2)


@pytest.mark.parametrize('bad', [True, 3.0, 1, 0, '4'])
def test_max_templates_must_be_an_int_of_at_least_two(processor, bad):
    with pytest.raises(ValueError, match='max_templates'):
        OnlineTracker(CentroidNet(), processor, 'all', max_templates=bad)


def test_the_tracker_holds_its_model_in_eval_mode_and_needs_a_model_or_a_runner(processor):
    net = CentroidNet().train()
    tracker = OnlineTracker(net, processor)
    assert tracker.model is net and not net.training
    assert (tracker.last_dropped_points, tracker.dropped_points) == (0, 0)
    with pytest.raises(ValueError, match='a model or a runner'):
        OnlineTracker(None, processor)


def test_an_empty_first_template_gives_no_points_with_the_scan_columns(processor):
    tracker = OnlineTracker(CentroidNet(), processor, 'first')
    tracker.init(car_scan(np.array([20.0, 0, 0])), car_box(np.array([0.0, 0.0, -0.8])))
    assert tracker.template_points().shape == (0, 4) and tracker.template_key() == ()


def test_point_columns_name_the_extra_features():
    from pcdet_sot.tracking.online_tracker import point_columns

    assert point_columns(3) == 'x, y, z'
    assert point_columns(6) == 'x, y, z, intensity, feature 4, feature 5'


def test_clean_scans_log_nothing_and_the_first_dirty_one_logs_once(processor, caplog):
    import logging

    centres, scans = moving_scans(4)
    tracker = OnlineTracker(CentroidNet(), processor)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot.tracking.online_tracker'):
        tracker.init(scans[0], car_box(centres[0]))
        tracker.track(scans[1])
        assert not caplog.records
        for scan in scans[2:]:
            dirty = scan.copy()
            dirty[:3, 0] = np.nan
            tracker.track(dirty)
            assert sum('NaN or inf' in r.message for r in caplog.records) == 1   # at the first dirty scan
    assert (tracker.last_dropped_points, tracker.dropped_points) == (3, 6)


def test_finish_without_a_foreground_flag_keeps_the_previous_box(processor):
    centres, scans = moving_scans(2)
    tracker = OnlineTracker(CentroidNet(), processor)
    tracker.init(scans[0], car_box(centres[0]))
    points, _ = tracker._clean(scans[1])
    assert tracker.prepare(points) is not None   # no rows dropped unless told
    assert (tracker.last_dropped_points, tracker.dropped_points) == (0, 0)
    box = tracker.finish(np.array([[0.3, 0.0, -0.8, 4.0, 1.8, 1.5, 0.0]]))
    assert tracker.last_status == 'no_foreground'
    np.testing.assert_allclose(box, car_box(centres[0]))


def test_a_crop_without_points_leaves_the_latest_crop_with_points_in_the_template(processor):
    centres, scans = moving_scans(3)
    tracker = OnlineTracker(CentroidNet(), processor)
    tracker.init(scans[0], car_box(centres[0]))
    tracker.track(scans[1])
    assert tracker.template_key() == (0, 1)
    assert tracker.prepare(tracker._clean(scans[2])[0]) is not None
    tracker.finish(np.array([[40.0, 40.0, -0.8, 4.0, 1.8, 1.5, 0.0]]), has_foreground=True)   # no points there
    assert tracker.last_status == 'ok' and tracker.template_key() == (0, 1)


def test_clean_points_names_a_wrong_column_count():
    from pcdet_sot.tracking.online_tracker import clean_points

    with pytest.raises(ValueError, match=r'points must be \(N, 4\).*got shape \(10, 5\)'):
        clean_points(np.zeros((10, 5), np.float32), 4)
    with pytest.raises(ValueError, match=r'got shape \(10,\)'):
        clean_points(np.zeros(10, np.float32), 4)


def test_track_batch_refuses_trackers_whose_runners_differ(processor):
    from pcdet_sot.inference.runner import FastPathOptions, TorchRunner

    net = CentroidNet()
    a = OnlineTracker(net, processor)
    b = OnlineTracker(net, processor, runner=TorchRunner(net, FastPathOptions(cache_template=False)))
    centres, scans = moving_scans(2)
    for t in (a, b):
        t.init(scans[0], car_box(centres[0]))
    with pytest.raises(ValueError, match='runner settings'):
        track_batch([a, b], [scans[1], scans[1]])


def test_track_batch_refuses_trackers_with_another_processor(processor):
    net = CentroidNet()
    a, b = OnlineTracker(net, processor), OnlineTracker(net, toy_processor())
    centres, scans = moving_scans(2)
    for t in (a, b):
        t.init(scans[0], car_box(centres[0]))
    with pytest.raises(ValueError, match='share one model and processor'):
        track_batch([a, b], [scans[1], scans[1]])


def test_integer_points_are_refused_naming_the_dtype(processor):
    """int32 coordinates (whole metres, or a float file read as integers) gave a heading of 0.02
    instead of -3.10; they are refused, at init and at track, as float64 points are converted."""
    from pcdet_sot.tracking.online_tracker import clean_points

    scan = car_scan(np.array([10.0, 5.0, -0.8]))
    with pytest.raises(ValueError, match=r'points must be floating-point \[x, y, z, intensity\].*got dtype int32'):
        clean_points(scan.astype(np.int32), 4)
    kept, _ = clean_points(scan.astype(np.float64), 4)
    assert kept.dtype == np.float32
    tracker = OnlineTracker(CentroidNet(), processor, 'first')
    with pytest.raises(ValueError, match='got dtype int64'):
        tracker.init(scan.astype(np.int64), car_box(np.array([10.0, 5.0, -0.8])))
    tracker.init(scan, car_box(np.array([10.0, 5.0, -0.8])))
    with pytest.raises(ValueError, match='got dtype int32'):
        tracker.track(scan.astype(np.int32))


def test_an_init_box_without_points_is_logged_once_with_the_box_and_the_point_count(processor, caplog):
    start = np.array([10.0, 5.0, -0.8])
    far = car_scan(start + [30.0, 0.0, 0.0])   # every point 30 m from the box
    tracker = OnlineTracker(CentroidNet(), processor, 'first')
    with caplog.at_level('WARNING', logger='pcdet_sot.tracking.online_tracker'):
        tracker.init(far, car_box(start))
        for _ in range(3):
            tracker.track(far)
    warnings = [r.getMessage() for r in caplog.records if 'tracker.init' in r.getMessage()]
    assert len(warnings) == 1 and tracker.last_status == 'empty_template'
    assert f'the box {np.round(car_box(start), 2).tolist()} holds 0 of the scan\'s {len(far)} points' in warnings[0]
    caplog.clear()
    with caplog.at_level('WARNING', logger='pcdet_sot.tracking.online_tracker'):
        OnlineTracker(CentroidNet(), processor, 'first').init(car_scan(start), car_box(start))
    assert 'tracker.init' not in caplog.text   # a box with points: nothing logged
