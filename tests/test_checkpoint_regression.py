"""Numeric regression of the shipped checkpoints (checkpoints/synthetic/*.pth).

A fixed small subset: synthetic sequence 19 (the first test sequence) made by the built-in
generator at seed 0 with 10 frames, the first 3 evaluated tracklets of each class, tracked
one-pass under the paper's protocol (``TEST.MOTION_MODEL none``, set here so that a change of
the configs' default does not move the reference), two tracklets per network call.

Why 0.1: Success and Precision are step functions of the per-frame errors. With 30 frames a
class moves by 5 / 30 = 0.17 when one frame's IoU or distance crosses one of the 21
thresholds, so a tolerance of 0.1 asks that no frame crosses a threshold: the numbers are
equal, not close. It leaves room for the last bits of float arithmetic only, which is what
differs between numpy 1.26 (the ``nuscenes`` extra pins it) and numpy 2.x; the references
were the same under numpy 1.26.4 and 2.4.6 (see docs/testing.md). A change to the
generator, the data processor, the network or the tracker that moves one frame across one
threshold fails here; a new checkpoint needs new references.
"""
from pathlib import Path

import pytest

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file
from pcdet_sot.datasets import build_dataloader
from pcdet_sot.datasets.synthetic import generate_sequences
from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.builder import build_model, tracker_factory

SEQUENCE, NUM_FRAMES, NUM_TRACKLETS = 19, 10, 3
CFGS = {'Car': 'cfgs/synthetic_models/pillartrack_small_car.yaml',
        'Pedestrian': 'cfgs/synthetic_models/pillartrack_small_ped.yaml'}
# class -> (Success, Precision, frames) of the subset with the shipped weights
REFERENCE = {'Car': (81.25, 93.92, 30), 'Pedestrian': (69.25, 94.75, 30)}


@pytest.fixture(scope='module')
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp('synthetic_regression')
    generate_sequences(root, [SEQUENCE], num_frames=NUM_FRAMES, seed=0)
    return root


@pytest.mark.parametrize('category', list(CFGS))
def test_shipped_checkpoint_scores_on_a_fixed_subset(data_root, category):
    cfg_file = CFGS[category]
    ckpt = ROOT_DIR / 'checkpoints' / 'synthetic' / f'{Path(cfg_file).stem}.pth'
    cfg = cfg_from_yaml_file(cfg_file)
    cfg.DATA_CONFIG.DATA_PATH = str(data_root / 'training')
    cfg.DATA_CONFIG.SPLITS[cfg.DATA_CONFIG.DATA_SPLIT['test']] = [SEQUENCE]
    cfg.TEST.MOTION_MODEL = 'none'
    test_set, _, _ = build_dataloader(cfg.DATA_CONFIG, batch_size=1, dist=False, training=False)
    tracklets = test_set.tracklets[:NUM_TRACKLETS]
    assert [len(t) for t in tracklets] == [NUM_FRAMES] * NUM_TRACKLETS
    model = build_model(cfg, ckpt)
    make_tracker = tracker_factory(cfg, model, test_set.processor)
    _, summary, _ = evaluator.evaluate(make_tracker, test_set.frame_dataset, tracklets, class_names=[category],
                                       batch_size=2, show_pbar=False)
    got = summary['classes'][category]
    success, precision, frames = REFERENCE[category]
    assert got['frames'] == frames
    assert got['success'] == pytest.approx(success, abs=0.1)
    assert got['precision'] == pytest.approx(precision, abs=0.1)
