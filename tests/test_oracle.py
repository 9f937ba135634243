"""Oracle runs (pcdet_sot/tracking/oracle.py, tools/test.py --oracle): the search centred on each
frame's ground truth, the template cut by the previous frame's ground truth."""
import json

import numpy as np
import pytest

from pcdet_sot.config import ROOT_DIR, cfg_from_yaml_file
from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.builder import tracker_factory
from pcdet_sot.tracking.online_tracker import OnlineTracker
from pcdet_sot.tracking.oracle import OracleTracker
from stand_in_net import CentroidNet, car_box, car_scan, toy_processor
from tool_utils import load_tool
from toy_world import toy_world


class CentreSpy(CentroidNet):
    """CentroidNet that records the search centres of its batches."""

    def __init__(self):
        super().__init__()
        self.centres = []

    def forward(self, batch_dict):
        self.centres.extend(batch_dict['search_center'].tolist())
        return super().forward(batch_dict)


@pytest.fixture(scope='module')
def processor():
    return toy_processor()


def cluttered_scan(centre, seed):
    """The car's points and a blob 2 m to its side, so the stand-in network's centroid is off the truth."""
    blob = car_scan(np.asarray(centre) + [0.0, 2.0, 0.0], n=200, seed=seed + 100, fill=0.3)
    return np.concatenate([car_scan(centre, seed=seed), blob])


def test_search_at_gt_centres_every_search_on_the_frames_truth(processor):
    world, tracklets = toy_world(2, seed=3)
    tracklets = [t for t in tracklets if t.category == 'Car']
    spies = {}
    for kind in ('oracle', 'own'):
        net = spies[kind] = CentreSpy()
        make = (lambda: OracleTracker(net, processor, 'first', oracles=['search_at_gt'])) if kind == 'oracle' \
            else (lambda: OnlineTracker(net, processor, 'first'))
        evaluator.track_tracklets(make, world, tracklets, show_pbar=False)
    truth = [[*box[:2], 0.0] for t in tracklets for box in t.boxes[1:]]
    assert sum(len(t) - 1 for t in tracklets) == len(spies['oracle'].centres) == len(truth) > 5
    np.testing.assert_allclose(spies['oracle'].centres, truth, atol=1e-5)
    # the tracker's own search is at its previous box: not the truth
    assert np.abs(np.array(spies['own'].centres) - truth).max() > 0.1
    # several tracklets a step: the same records
    net = spies['oracle'] = CentreSpy()
    batched = evaluator.track_tracklets(lambda: OracleTracker(net, processor, 'first', oracles=['search_at_gt']),
                                        world, tracklets, batch_size=3, show_pbar=False)
    sequential = evaluator.track_tracklets(
        lambda: OracleTracker(CentroidNet(), processor, 'first', oracles=['search_at_gt']), world, tracklets,
        show_pbar=False)
    np.testing.assert_allclose([r['pred_box'] for r in batched], [r['pred_box'] for r in sequential], atol=1e-5)


def test_template_from_gt_cuts_the_template_by_the_previous_truth(processor):
    centres = [np.array([10.0, 5.0, -0.8]) + [0.6 * k, -0.3 * k, 0.0] for k in range(5)]
    scans = [cluttered_scan(c, seed=k) for k, c in enumerate(centres)]
    truth = [car_box(c) for c in centres]
    for kind in ('oracle', 'own'):
        tracker = OracleTracker(CentroidNet(), processor, 'first_and_previous', oracles=['template_from_gt']) \
            if kind == 'oracle' else OnlineTracker(CentroidNet(), processor, 'first_and_previous')
        tracker.init(scans[0], truth[0])
        first = processor.crop_template(scans[0], truth[0])
        for k in range(1, 5):
            if kind == 'oracle':
                tracker.see_ground_truth(truth[k])
            box = tracker.track(scans[k])
            cut_by = truth[k] if kind == 'oracle' else box   # the next step's template: the previous frame's
            np.testing.assert_array_equal(tracker.template_points(),
                                          np.concatenate([first, processor.crop_template(scans[k], cut_by)]))
            assert np.abs(box[:3] - truth[k][:3]).max() > 0.2   # the prediction is off the truth: the crops differ
            assert len(processor.crop_template(scans[k], box)) != len(processor.crop_template(scans[k], truth[k]))


def test_a_step_without_the_truth_is_refused(processor):
    tracker = OracleTracker(CentroidNet(), processor, 'first', oracles=['template_from_gt'])
    start = np.array([10.0, 5.0, -0.8])
    tracker.init(car_scan(start), car_box(start))
    tracker.see_ground_truth(car_box(start))
    tracker.track(car_scan(start, seed=1))
    with pytest.raises(RuntimeError, match='see_ground_truth'):   # each step needs its own frame's box
        tracker.track(car_scan(start, seed=2))
    with pytest.raises(ValueError, match=r"distinct names of search_at_gt, template_from_gt, got \['search'\]"):
        OracleTracker(CentroidNet(), processor, 'first', oracles=['search'])
    cfg = cfg_from_yaml_file(ROOT_DIR / 'cfgs' / 'synthetic_models' / 'pillartrack_small_car.yaml')
    with pytest.raises(ValueError, match='not the baseline constant_velocity'):
        tracker_factory(cfg, baseline='constant_velocity', oracles=('search_at_gt',))


def test_test_tool_writes_oracle_runs_to_their_own_folder(tmp_path, capsys):
    from tiny_synthetic import make_tiny_dataset

    _, cfg_file = make_tiny_dataset(tmp_path)
    test_tool = load_tool('test')
    with pytest.raises(SystemExit):
        test_tool.parse_config(['--cfg_file', str(cfg_file), '--tracker', 'previous', '--oracle', 'search_at_gt'])
    assert '--oracle runs the network' in capsys.readouterr().err
    ckpt = ROOT_DIR / 'checkpoints' / 'synthetic' / 'pillartrack_small_car.pth'
    common = ['--cfg_file', str(cfg_file), '--ckpt', str(ckpt), '--output_root', str(tmp_path / 'out'),
              '--max_tracklets', '1']
    for oracle in ([], ['--oracle', 'search_at_gt', 'template_from_gt']):
        test_tool.main(common + oracle)
    eval_dir = tmp_path / 'out' / 'tiny_models' / 'tiny_car' / 'default' / 'eval'
    name = 'pillartrack_small_car_oracle_search_at_gt+template_from_gt'
    assert sorted(p.name for p in eval_dir.iterdir() if p.is_dir()) == ['pillartrack_small_car', name]
    runs = {folder: eval_dir / folder / 'test' / 'default' for folder in ('pillartrack_small_car', name)}
    assert json.loads((runs[name] / 'summary.json').read_text())['oracle'] == ['search_at_gt', 'template_from_gt']
    own, oracle = (json.loads((runs[k] / 'results.json').read_text()) for k in ('pillartrack_small_car', name))
    assert len(own) == len(oracle) > 1 and own[0]['pred_box'] == oracle[0]['pred_box']
    assert all(a['pred_box'] != b['pred_box'] for a, b in zip(own[1:], oracle[1:]))   # the oracle ran
