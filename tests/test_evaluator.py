import numpy as np
import pytest

from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.baselines import ConstantVelocityTracker, PreviousBoxTracker, build_baseline
from pcdet_sot.tracking.metrics import success_auc
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch
from pcdet_sot.utils.common_utils import merge_results_dist, shard_indices
from stand_in_net import CentroidNet, toy_processor
from toy_world import ToyFrames, toy_tracklets, toy_world


@pytest.fixture(scope='module')
def world():
    return toy_world(num_sequences=3, seed=3)


def test_one_pass_records_previous_box(world):
    frames, tracklets = world
    records = evaluator.track_tracklets(PreviousBoxTracker, frames, tracklets, show_pbar=False)
    assert len(records) == sum(len(t) for t in tracklets)
    assert [(r['tracklet'], r['frame_index']) for r in records] == \
        [(i, k) for i, t in enumerate(tracklets) for k in range(len(t))]
    for rec in records:
        t = tracklets[rec['tracklet']]
        assert rec['frame'] == t.frames[rec['frame_index']]
        assert rec['category'] == t.category and rec['seq'] == t.seq
        np.testing.assert_allclose(rec['pred_box'], t.boxes[0])
        # the box never moves: the error is the object's displacement since the first frame
        expected = np.linalg.norm(t.boxes[rec['frame_index'], :3] - t.boxes[0, :3])
        assert rec['distance'] == pytest.approx(expected)
        if rec['frame_index'] == 0:
            assert rec['status'] == 'init' and rec['iou'] == pytest.approx(1.0) and rec['distance'] == 0


def test_summary_pools_frames_per_class(world):
    frames, tracklets = world
    records, summary, timing = evaluator.evaluate(PreviousBoxTracker, frames, tracklets,
                                                  class_names=['Car', 'Pedestrian', 'Van'], show_pbar=False)
    for name in ('Car', 'Pedestrian'):
        ious = [r['iou'] for r in records if r['category'] == name]
        assert summary['classes'][name]['frames'] == sum(len(t) for t in tracklets if t.category == name)
        assert summary['classes'][name]['success'] == pytest.approx(success_auc(ious))
    assert summary['missing'] == ['Van']
    assert summary['mean_by_frame']['frames'] == len(records)
    assert timing['track_frames'] == len(records) - len(tracklets)


def test_constant_velocity_beats_previous_box_on_moving_objects(world):
    frames, tracklets = world
    _, prev, _ = evaluator.evaluate(PreviousBoxTracker, frames, tracklets, show_pbar=False)
    _, cv, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    assert cv['mean_by_frame']['success'] > prev['mean_by_frame']['success'] + 10
    assert cv['mean_by_frame']['precision'] > prev['mean_by_frame']['precision'] + 10


def test_constant_velocity_keeps_prediction_on_an_empty_scan():
    frames = ToyFrames(num_sequences=1, objects_per_sequence=1, num_frames=6, seed=1)
    t = toy_tracklets(frames)[0]
    tracker = ConstantVelocityTracker()
    tracker.init(frames.get_points(t.seq, t.frames[0]), t.boxes[0])
    b1 = tracker.track(frames.get_points(t.seq, t.frames[1]))
    assert tracker.last_status == 'ok'
    velocity = tracker.motion.velocity.copy()
    assert np.linalg.norm(velocity) > 0.01
    b2 = tracker.track(np.zeros((0, 4), np.float32))
    assert tracker.last_status == 'empty_search'
    # extrapolated by the velocity held before the empty scan
    np.testing.assert_allclose(b2[:2], b1[:2] + velocity)
    np.testing.assert_allclose(b2[3:], t.boxes[0][3:])


def test_shards_cover_each_frame_once_and_merge_to_the_single_run(world):
    frames, tracklets = world
    full = evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    for world_size in (2, 4, 5):  # 9 tracklets: none of these divides evenly
        shards = [shard_indices(len(tracklets), r, world_size) for r in range(world_size)]
        assert sorted(i for s in shards for i in s) == list(range(len(tracklets)))
        parts = [evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets, s, show_pbar=False)
                 for s in shards]
        merged = sorted((r for p in parts for r in p), key=lambda r: (r['tracklet'], r['frame_index']))
        assert merged == full


def test_merge_rejects_duplicates():
    items = [{'k': (0, 1)}, {'k': (0, 0)}]
    assert merge_results_dist(items, key=lambda r: r['k']) == [{'k': (0, 0)}, {'k': (0, 1)}]
    with pytest.raises(RuntimeError, match='more than one rank'):
        merge_results_dist(items + [{'k': (0, 1)}], key=lambda r: r['k'])


def test_batch_size_runs_track_batch_and_gives_the_batch_1_records(world, monkeypatch):
    """Online trackers with batch_size 4 advance through track_batch, up to 4 at a time, with
    fewer network calls and the same records as one by one; baselines are stepped one by one."""
    frames, tracklets = world
    processor = toy_processor()
    batches = []

    def spy(trackers, points_list):
        batches.append(len(trackers))
        return track_batch(trackers, points_list)

    monkeypatch.setattr(evaluator, 'track_batch', spy)
    runs = {}
    for batch_size in (1, 4):
        net = CentroidNet()
        records = evaluator.track_tracklets(lambda: OnlineTracker(net, processor, 'first'), frames, tracklets,
                                            batch_size=batch_size, show_pbar=False)
        runs[batch_size] = (records, net.calls, list(batches))
        batches.clear()
    (one, one_calls, one_batches), (four, four_calls, four_batches) = runs[1], runs[4]
    assert one_batches == [] and max(four_batches) == 4 and min(four_batches) >= 1
    assert sum(four_batches) == sum(len(t) - 1 for t in tracklets) and four_calls < one_calls
    assert {r['status'] for r in one} >= {'init', 'ok'}
    assert [{k: v for k, v in r.items() if k not in ('pred_box', 'iou', 'distance')} for r in one] == \
        [{k: v for k, v in r.items() if k not in ('pred_box', 'iou', 'distance')} for r in four]
    for key in ('pred_box', 'iou', 'distance'):
        np.testing.assert_allclose([r[key] for r in one], [r[key] for r in four], atol=1e-5)
    cv_one = evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    assert evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets, batch_size=4,
                                     show_pbar=False) == cv_one and batches == []


def test_build_baseline_names():
    assert isinstance(build_baseline('previous'), PreviousBoxTracker)
    with pytest.raises(ValueError, match='constant_velocity'):
        build_baseline('kalman')


def test_progress_bar_names_the_classes_and_the_tracker(world, monkeypatch):
    frames, tracklets = world
    seen = []
    real = evaluator.tqdm.tqdm

    def spy(*args, **kwargs):
        seen.append(kwargs.get('desc'))
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluator.tqdm, 'tqdm', spy)
    evaluator.evaluate(PreviousBoxTracker, frames, tracklets[:1], class_names=['Car'], show_pbar=False,
                       tracker_name='previous')
    assert seen == ['tracking Car with previous']
    assert evaluator.progress_label() == 'tracking objects'
