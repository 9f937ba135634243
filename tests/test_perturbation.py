"""Seeded tracklet perturbations (pcdet_sot/tracking/perturbation.py) and the evaluator on them."""
import numpy as np
import pytest

from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.baselines import ConstantVelocityTracker, PreviousBoxTracker
from pcdet_sot.tracking.perturbation import (MAX_ROTATION, MAX_TRANSLATION, PERTURBATIONS, PerturbedTracklets,
                                             SimilarityTransform, draw_transform, tracklet_rng)
from pcdet_sot.utils.box_utils import points_in_boxes_mask
from toy_world import toy_world


@pytest.fixture(scope='module')
def world():
    return toy_world(num_sequences=2, seed=5)


def test_points_inside_the_box_stay_inside_and_outside_stay_outside(world):
    frames, tracklets = world
    for kind in PERTURBATIONS[1:]:
        perturbed = PerturbedTracklets(frames, tracklets, kind, seed=1)
        for trk, ptrk, tf in zip(tracklets, perturbed.tracklets, perturbed.transforms):
            assert not tf.is_identity
            for k in (0, len(trk) - 1):
                points = frames.get_points(trk.seq, trk.frames[k])
                moved = perturbed.get_points(ptrk.seq, ptrk.frames[k])
                assert moved.dtype == points.dtype and moved.shape == points.shape
                np.testing.assert_array_equal(moved[:, 3:], points[:, 3:])
                # shrink / grow the box a little so float rounding at the faces cannot flip a point
                inner, outer = trk.boxes[k].copy(), trk.boxes[k].copy()
                inner[3:6] *= 0.99
                outer[3:6] *= 1.01
                inside = points_in_boxes_mask(points, inner[None])[:, 0]
                outside = ~points_in_boxes_mask(points, outer[None])[:, 0]
                assert inside.sum() > 50 and outside.sum() > 50
                new_box = ptrk.boxes[k]
                assert points_in_boxes_mask(moved[inside], new_box[None]).all()
                assert not points_in_boxes_mask(moved[outside], new_box[None]).any()
                # the annotations of the key are the same boxes
                ann = perturbed.get_annotations(ptrk.seq)
                row = (ann['frames'] == trk.frames[k]) & (ann['obj_ids'] == trk.obj_id)
                np.testing.assert_allclose(ann['boxes'][row][0], new_box)


def test_draws_are_seeded_per_tracklet_and_within_the_ranges(world):
    frames, tracklets = world
    first = PerturbedTracklets(frames, tracklets, 'translation', seed=7).transforms
    again = PerturbedTracklets(frames, tracklets, 'translation', seed=7).transforms
    other = PerturbedTracklets(frames, tracklets, 'translation', seed=8).transforms
    assert first == again and first != other
    # a subset (reversed order) gets the same draws: they depend on the tracklet, not the list
    subset = PerturbedTracklets(frames, tracklets[::-2], 'translation', seed=7).transforms
    assert subset == first[::-2]
    assert len({tf.translation for tf in first}) == len(first)  # one draw per tracklet
    for tf in first:
        assert tf.scale == 1.0 and tf.rotation == 0.0
        assert all(abs(v) <= MAX_TRANSLATION for v in tf.translation)
    rng = tracklet_rng(0, '0000', 1)
    draws = [draw_transform(k, rng) for k in ('scale', 'rotation') for _ in range(200)]
    scales, angles = [d.scale for d in draws[:200]], [d.rotation for d in draws[200:]]
    assert 0.8 <= min(scales) < 0.85 and 1.15 < max(scales) <= 1.2
    assert -MAX_ROTATION <= min(angles) < -0.9 * MAX_ROTATION and 0.9 * MAX_ROTATION < max(angles) <= MAX_ROTATION
    xy = draw_transform('translation', tracklet_rng(0, '0000', 1), translation_axes='xy')
    assert xy.translation[2] == 0.0 and xy.translation[0] != 0.0


def test_zero_strength_and_none_are_the_identity(world):
    frames, tracklets = world
    for kind, strength in [('none', 1.0)] + [(k, 0.0) for k in PERTURBATIONS[1:]]:
        perturbed = PerturbedTracklets(frames, tracklets, kind, seed=3, strength=strength)
        for trk, ptrk, tf in zip(tracklets, perturbed.tracklets, perturbed.transforms):
            assert tf.is_identity
            np.testing.assert_array_equal(ptrk.boxes, trk.boxes)
            assert ptrk.frames == trk.frames and ptrk.category == trk.category
            f = trk.frames[0]
            np.testing.assert_array_equal(perturbed.get_points(ptrk.seq, f), frames.get_points(trk.seq, f))
            np.testing.assert_array_equal(tf.apply_points(frames.get_points(trk.seq, f)),
                                          frames.get_points(trk.seq, f))
    half = draw_transform('rotation', tracklet_rng(3, 's', 0), strength=0.5)
    full = draw_transform('rotation', tracklet_rng(3, 's', 0), strength=1.0)
    assert half.rotation == pytest.approx(0.5 * full.rotation)


def test_box_transform_matches_the_point_transform():
    tf = SimilarityTransform(scale=1.1, rotation=0.7, translation=(1.0, -2.0, 0.5))
    box = np.array([[3.0, 4.0, -1.0, 4.0, 2.0, 1.5, 3.0]])
    out = tf.apply_boxes(box)[0]
    np.testing.assert_allclose(out[:3], tf.apply_points(box[:, :3])[0])
    np.testing.assert_allclose(out[3:6], box[0, 3:6] * 1.1)
    assert out[6] == pytest.approx(3.7 - 2 * np.pi)  # wrapped into [-pi, pi)
    with pytest.raises(ValueError, match='positive finite scale'):
        SimilarityTransform(scale=0.0)
    with pytest.raises(ValueError, match="valid: none, scale, translation, rotation"):
        draw_transform('shear', np.random.default_rng(0))
    with pytest.raises(ValueError, match='strength'):
        draw_transform('scale', np.random.default_rng(0), strength=-1)
    with pytest.raises(ValueError, match="letters of 'xyz'"):
        draw_transform('translation', np.random.default_rng(0), translation_axes='xw')


def test_wrapper_rejects_unknown_keys_and_duplicate_tracklets(world):
    frames, tracklets = world
    perturbed = PerturbedTracklets(frames, tracklets, 'scale')
    with pytest.raises(KeyError, match='no tracklet key'):
        perturbed.get_points(tracklets[0].seq, tracklets[0].frames[0])
    with pytest.raises(ValueError, match='listed twice'):
        PerturbedTracklets(frames, tracklets + tracklets[:1], 'scale')
    assert perturbed.frame_ids(perturbed.tracklets[0].seq) == frames.frame_ids(tracklets[0].seq)
    assert perturbed.category_names('All') == ('Car', 'Pedestrian')


def test_evaluator_runs_on_the_wrapper_and_the_motion_model_is_equivariant(world):
    """The constant-velocity baseline commutes with a similarity transform, so the one
    evaluator on the perturbed tracklets must give the same IoUs, and distances x scale."""
    frames, tracklets = world
    clean, clean_summary, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    for kind in PERTURBATIONS:
        perturbed = PerturbedTracklets(frames, tracklets, kind, seed=11)
        records, summary, _ = evaluator.evaluate(ConstantVelocityTracker, perturbed, perturbed.tracklets,
                                                 show_pbar=False)
        assert len(records) == len(clean)
        scale = np.array([perturbed.transforms[r['tracklet']].scale for r in records])
        np.testing.assert_allclose([r['iou'] for r in records], [r['iou'] for r in clean], atol=1e-6)
        np.testing.assert_allclose([r['distance'] for r in records], scale * [r['distance'] for r in clean],
                                   atol=1e-6)
        np.testing.assert_allclose([r['gt_box'] for r in records],
                                   np.concatenate([t.boxes for t in perturbed.tracklets]), atol=1e-9)
        if kind != 'scale':
            # key by key: pytest.approx refuses a dict holding lists (the 95% intervals) since pytest 9.2
            got, want = summary['mean_by_frame'], clean_summary['mean_by_frame']
            assert set(got) == set(want) >= {'success', 'precision', 'success_interval', 'precision_interval'}
            for key in want:
                assert got[key] == pytest.approx(want[key], abs=1e-6), (kind, key)
    # records name the tracklet keys of the wrapper
    perturbed = PerturbedTracklets(frames, tracklets, 'scale', seed=11)
    records = evaluator.track_tracklets(PreviousBoxTracker, perturbed, perturbed.tracklets, show_pbar=False)
    assert {r['seq'] for r in records} == {t.seq for t in perturbed.tracklets}
