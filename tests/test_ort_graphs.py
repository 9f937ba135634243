"""The ONNX Runtime engine of the dense graphs (``TEST.FAST_PATH.DENSE_ENGINE: onnxruntime``, issue 18)."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from pcdet_sot.config import cfg_from_yaml_file
from pcdet_sot.config_schema import check_config
from pcdet_sot.inference.graphs import DenseGraphs
from pcdet_sot.inference.parity import jittered_samples
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner, dense_graphs
from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

from stand_in_net import car_box, car_scan

pytest.importorskip('onnxruntime', reason='the onnxruntime engine needs the onnx extra (pip install -e ".[onnx]")')

CENTRE = np.array([12.0, 3.0, -0.8])
CFG = 'cfgs/synthetic_models/pillartrack_small_car.yaml'
ORT = FastPathOptions(dense_engine='onnxruntime')


def test_ort_graphs_agree_with_the_eager_modules_at_every_batch_size(small_car_network):
    model, processor = small_car_network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 5)
    runner = TorchRunner(model, replace(ORT, batch_threads=1))   # graphs counted per batch, not per chunk
    eager = TorchRunner(model, FastPathOptions(dense_engine='eager'))
    assert type(runner.graphs).__name__ == 'OrtDenseGraphs'
    built = []
    for batch in ([samples[0]], samples[1:4], samples, samples[:2]):
        fast, plain = runner.predict(batch), eager.predict(batch)
        np.testing.assert_allclose(fast[0], plain[0], atol=1e-5)
        np.testing.assert_allclose(fast[2], plain[2], atol=1e-6)
        np.testing.assert_array_equal(fast[1], plain[1])
        built.append(runner.graphs.traces)
    # batch 1: backbone on 2 maps + neck/head on 1 pair (fixed shapes); 3 and 5 share the
    # dynamic-batch graphs (backbone on 6 and 10 maps, neck/head on 3 and 5 pairs); batch 2:
    # the backbone's 4 maps are dynamic, its 2 pairs fixed
    assert built == [2, 4, 4, 5]
    assert {key[1] for key in runner.graphs.graphs} == {1, 2, 'dynamic'}


def test_ort_engine_tracks_as_torchscript_in_closed_loop(small_car_network):
    model, processor = small_car_network
    boxes = {}
    for engine in ('torchscript', 'onnxruntime'):
        runner = TorchRunner(model, FastPathOptions(dense_engine=engine))
        trackers = [OnlineTracker(model, processor, runner=runner) for _ in range(2)]
        for i, t in enumerate(trackers):
            t.init(car_scan(CENTRE + [0.5 * i, 0, 0]), car_box(CENTRE + [0.5 * i, 0, 0]))
        out = []
        for step in range(4):
            scans = [car_scan(CENTRE + [0.5 * i + 0.2 * step, 0, 0]) for i in range(2)]
            out.append(track_batch(trackers, scans))
        boxes[engine] = np.array(out)
    np.testing.assert_allclose(boxes['onnxruntime'], boxes['torchscript'], atol=1e-4)


def test_ort_graph_threads_follow_torch_at_build_time(small_car_network):
    model, processor = small_car_network
    sample = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 1)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        runner = TorchRunner(model, ORT)
        runner.predict(sample)
        session = next(iter(runner.graphs.graphs.values())).session
        assert session.get_session_options().intra_op_num_threads == 1
        assert session.get_session_options().get_session_config_entry('session.intra_op.allow_spinning') == '0'
    finally:
        torch.set_num_threads(before)


def test_dense_engine_values_and_the_renamed_key_are_named(small_car_network):
    model, _ = small_car_network
    with pytest.raises(ValueError, match="DENSE_ENGINE 'ort' is not an engine; valid: torchscript, onnxruntime, "
                                         "mixed, eager"):
        FastPathOptions(dense_engine='ort')
    with pytest.raises(KeyError, match='TORCHSCRIPT is now DENSE_ENGINE'):
        FastPathOptions.from_config({'FAST_PATH': {'TORCHSCRIPT': False}})
    assert FastPathOptions.from_config({'FAST_PATH': {'DENSE_ENGINE': 'onnxruntime'}}) == ORT
    assert FastPathOptions.reference().dense_engine == 'eager'
    assert TorchRunner(model, FastPathOptions(dense_engine='eager')).graphs is None
    assert TorchRunner(model, FastPathOptions(dense_engine='onnxruntime', precision='int8')).graphs is None
    with pytest.raises(ValueError, match='onnxruntime runs on the CPU, the runner device is cuda'):
        dense_graphs('onnxruntime', model, 'cuda')
    assert type(dense_graphs('mixed', model, 'cuda')) is DenseGraphs   # the shipped configs' engine on a GPU
    with pytest.raises(ValueError, match="'eager' builds no graphs; valid: torchscript, onnxruntime, mixed$"):
        dense_graphs('eager', model, 'cpu')


def test_dense_engine_is_a_string_key_of_the_config_schema():
    cfg = cfg_from_yaml_file(CFG)
    cfg.TEST.FAST_PATH.DENSE_ENGINE = 'onnxruntime'
    check_config(cfg)
    cfg.TEST.FAST_PATH.DENSE_ENGINE = True
    with pytest.raises(ValueError, match='DENSE_ENGINE'):
        check_config(cfg)


def test_mixed_engine_runs_one_trackers_frame_in_ort_and_larger_batches_in_torchscript(small_car_network):
    """DENSE_ENGINE mixed: the fixed-shape ONNX Runtime graphs for 1-2 maps / pairs, TorchScript
    graphs (fused from FUSION_MIN_BATCH) for the rest; every batch agrees with the eager modules."""
    model, processor = small_car_network
    samples = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 5)
    runner = TorchRunner(model, FastPathOptions(dense_engine='mixed', batch_threads=1))
    eager = TorchRunner(model, FastPathOptions(dense_engine='eager'))
    assert type(runner.graphs).__name__ == 'MixedDenseGraphs'
    for batch in ([samples[0]], samples[:2], samples[1:4], samples):
        fast, plain = runner.predict(batch), eager.predict(batch)
        np.testing.assert_allclose(fast[0], plain[0], atol=1e-5)
        np.testing.assert_allclose(fast[2], plain[2], atol=1e-6)
        np.testing.assert_array_equal(fast[1], plain[1])
    def batch(key):   # ONNX Runtime keys hold the batch, TorchScript keys the input shapes
        if len(key) == 4:
            return key[1]
        shapes = key[1]
        while isinstance(shapes[0], tuple):
            shapes = shapes[0]
        return shapes[0]
    kinds = {(key[0], batch(key)): type(graph).__name__ for key, graph in runner.graphs.graphs.items()}
    # batch 1: backbone on 2 maps, 1 pair; batch 2: 4 maps (TorchScript), 2 pairs; 3: 6 maps, 3 pairs; 5: 10, 5
    assert kinds == {('backbone', 2): 'OrtGraph', ('neck_head', 1): 'OrtGraph', ('neck_head', 2): 'OrtGraph',
                     ('backbone', 4): 'RecursiveScriptModule', ('backbone', 6): 'RecursiveScriptModule',
                     ('neck_head', 3): 'RecursiveScriptModule', ('backbone', 10): 'RecursiveScriptModule',
                     ('neck_head', 5): 'RecursiveScriptModule'}


def test_ort_sessions_flush_denormals_when_the_runner_does(small_car_network):
    """torch.set_flush_denormal sets the calling thread only: ONNX Runtime's own threads are told."""
    model, processor = small_car_network
    sample = jittered_samples(processor, car_scan(CENTRE), car_box(CENTRE), 1)
    class Unflushed(TorchRunner):   # bench_speed's unflushed paths
        flushes_denormals = False

    for flush in (True, False):
        runner = (TorchRunner if flush else Unflushed)(model, FastPathOptions(dense_engine='mixed'))
        runner.predict(sample)
        options = next(iter(runner.graphs.graphs.values())).session.get_session_options()
        if flush:
            assert options.get_session_config_entry('session.set_denormal_as_zero') == '1'
        else:
            with pytest.raises(RuntimeError, match='set_denormal_as_zero'):   # not set
                options.get_session_config_entry('session.set_denormal_as_zero')


class _Hold(torch.nn.Module):
    """Traced while another thread builds a graph: waits inside its trace for ``release``."""

    def __init__(self, entered, release):
        super().__init__()
        self.entered, self.release = entered, release

    def forward(self, x):
        self.entered.set()
        self.release.wait(10)
        return x + 1


class _WarnsWhenTraced(torch.nn.Module):
    """A Python branch on a tensor: the tracer warns (TracerWarning), after ``go``."""

    def __init__(self, inside, go):
        super().__init__()
        self.inside, self.go = inside, go

    def forward(self, x):
        if torch.jit.is_tracing():   # the build also runs it eagerly first, to count the outputs
            self.inside.set()
            self.go.wait(10)
        return x * 2 if x.sum() > 0 else x


def test_two_threads_building_graphs_print_no_tracer_warning(small_car_network):
    """A TorchScript build (frozen_trace: a PFN product or a dense graph) and an ONNX Runtime build on
    two chunk threads (BATCH_THREADS): each silenced the tracer with warnings.catch_warnings, whose
    filters are process-wide, so the first to finish put the filters back while the other traced
    and its TracerWarnings were printed (tools/test.py --batch_size 8). Traces take turns now."""
    import threading
    import warnings

    from pcdet_sot.inference.graphs import frozen_trace
    from pcdet_sot.inference.ort_graphs import OrtDenseGraphs

    model, _ = small_car_network
    ort = OrtDenseGraphs(model, 'cpu')
    entered, release, inside, go = (threading.Event() for _ in range(4))
    x = torch.ones(2, 3)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter('always')
        first = threading.Thread(target=frozen_trace, args=(_Hold(entered, release).eval(), x))
        first.start()
        assert entered.wait(10)
        second = threading.Thread(target=ort.build, args=(('probe', 2, None, 1), _WarnsWhenTraced(inside, go).eval(),
                                                          (x,)))
        second.start()
        inside.wait(2)   # the ONNX Runtime export is tracing (before: at once; now: after the first build)
        release.set()
        first.join(10)
        go.set()
        second.join(10)
    tracer = [w for w in seen if issubclass(w.category, torch.jit.TracerWarning)]
    assert not tracer, [str(w.message)[:120] for w in tracer]
