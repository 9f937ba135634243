"""DENSE_ENGINE auto (pcdet_sot/inference/auto_graphs.py): per graph and shape the fastest candidate
engine whose outputs agree with the module's forward is kept, one that breaks parity never is, and
the choice is logged once per shape."""
import logging
import time

import torch

from pcdet_sot.inference.auto_graphs import CANDIDATES, AutoDenseGraphs
from pcdet_sot.inference.graphs import DenseGraphs
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.inference.tracing import FusionUnavailable, shapes


class Delayed(DenseGraphs):
    """A candidate engine: TorchScript graphs that sleep ``delay`` s per call and add ``shift`` to every output."""

    def __init__(self, model, delay, shift=0.0):
        super().__init__(model, 'cpu', fusion=False)
        self.delay, self.shift = delay, shift

    def build(self, key, wrapper, example):
        graph = super().build(key, wrapper, example)

        def run(*args):
            time.sleep(self.delay)
            return tuple(t + self.shift for t in graph(*args))
        return run


def maps(model, num):
    scatter = model.map_to_bev
    canvas = torch.rand(num, scatter.ny, scatter.nx, scatter.num_bev_features, generator=torch.Generator().manual_seed(0))
    return canvas.permute(0, 3, 1, 2)


def test_the_fastest_candidate_within_the_parity_bound_is_kept_and_logged_once_per_shape(small_car_network, caplog):
    model, _ = small_car_network
    candidates = {'slow': Delayed(model, 0.02), 'fast': Delayed(model, 0.002), 'wrong': Delayed(model, 0.0, 1.0)}
    auto = AutoDenseGraphs(model, 'cpu', candidates=candidates)
    two, one = maps(model, 2), maps(model, 1)
    with caplog.at_level(logging.INFO, logger='pcdet_sot.inference.auto_graphs'), torch.inference_mode():
        expected = model.backbone_2d({'spatial_features': two})['multi_scale_features']
        for x in (two, two, one):
            out = auto.backbone(model.backbone_2d, {'spatial_features': x})['multi_scale_features']
        again = auto.backbone(model.backbone_2d, {'spatial_features': two})['multi_scale_features']
    assert auto.choice == {('backbone', shapes(two)): 'fast', ('backbone', shapes(one)): 'fast'}   # never 'wrong'
    for got, want in zip(again, expected):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    assert out[0].shape[0] == 1
    logs = [r.getMessage() for r in caplog.records if 'DENSE_ENGINE auto' in r.getMessage()]
    assert len(logs) == 2 and all('runs in fast' in m and 'outside the parity bound or not built: wrong' in m
                                  for m in logs), logs
    assert not candidates['slow'].graphs and not candidates['wrong'].graphs and len(candidates['fast'].graphs) == 2


def test_no_candidate_within_the_bound_runs_eager(small_car_network):
    model, _ = small_car_network
    auto = AutoDenseGraphs(model, 'cpu', candidates={'wrong': Delayed(model, 0.0, 1.0)})
    x = maps(model, 2)
    with torch.inference_mode():
        out = auto.backbone(model.backbone_2d, {'spatial_features': x})['multi_scale_features']
        expected = model.backbone_2d({'spatial_features': x})['multi_scale_features']
    assert 'backbone' in auto.eager and not auto.backbone_applies
    for got, want in zip(out, expected):
        torch.testing.assert_close(got, want)


def test_the_runner_builds_auto_with_every_engine_as_a_candidate(small_car_network):
    model, _ = small_car_network
    runner = TorchRunner(model, FastPathOptions(dense_engine='auto', batch_threads=1))
    assert isinstance(runner.graphs, AutoDenseGraphs) and set(runner.graphs.candidates) == set(CANDIDATES)
    runner.prepare((1,))   # the backbone on 2 and 1 maps, the neck + head on 1 pair
    assert len(runner.graphs.choice) == 3 and set(runner.graphs.choice.values()) <= set(CANDIDATES)


class Unfusable(DenseGraphs):
    def build(self, key, wrapper, example):
        raise FusionUnavailable('this torch build does not fuse it')


def test_a_candidate_that_cannot_fuse_is_left_out_and_named(small_car_network, caplog):
    model, _ = small_car_network
    candidates = {'unfusable': Unfusable(model, 'cpu'), 'plain': DenseGraphs(model, 'cpu')}
    auto = AutoDenseGraphs(model, 'cpu', candidates=candidates)
    x = maps(model, 2)
    with caplog.at_level(logging.INFO, logger='pcdet_sot.inference.auto_graphs'), torch.inference_mode():
        auto.backbone(model.backbone_2d, {'spatial_features': x})
    assert auto.choice == {('backbone', shapes(x)): 'plain'} and 'not built: unfusable' in caplog.text
