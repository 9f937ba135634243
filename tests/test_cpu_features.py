"""TEST.FAST_PATH.PRECISION and training's --use_amp check the CPU (pcdet_sot/utils/cpu_features.py):
the fast path refuses what this CPU would emulate (int8 without VNNI: a warning), training falls
back to fp32 with a warning."""
import logging

import pytest
import torch
from easydict import EasyDict

from pcdet_sot.inference import build_runner
from pcdet_sot.inference.runner import FastPathOptions, TorchRunner
from pcdet_sot.utils import cpu_features
from pcdet_sot.utils.cpu_features import EmulatedOnThisCpu, check_precision, training_autocast

SUPPORT = ('_is_avx512_bf16_supported', '_is_amx_tile_supported', '_is_avx2_supported', '_is_vnni_supported')


@pytest.fixture
def cpu(monkeypatch):
    """``cpu(**flags)``: an x86 CPU with only the given torch.cpu support functions True."""
    def set_flags(**flags):
        monkeypatch.setattr(cpu_features, 'is_x86', lambda: True)
        for name in SUPPORT:
            monkeypatch.setattr(torch.cpu, name, lambda on=flags.get(name[4:-10], False): on)
    return set_flags


BF16_REFUSED = (r'TEST.FAST_PATH.PRECISION bf16: bf16 on this CPU \(.*: no AVX512-BF16, no AMX\) is emulated, about '
                r'10x slower than fp32 \(1471 ms against 144 ms per frame .*; set TEST.FAST_PATH.PRECISION fp32')


def test_bf16_is_refused_where_the_cpu_would_emulate_it(small_car_network, cpu):
    model, _ = small_car_network
    cpu(avx2=True, vnni=True)
    with pytest.raises(EmulatedOnThisCpu, match=BF16_REFUSED):
        TorchRunner(model, FastPathOptions(precision='bf16'))
    with pytest.raises(EmulatedOnThisCpu, match=BF16_REFUSED):   # from a config's TEST.FAST_PATH
        build_runner(EasyDict(TEST={'FAST_PATH': {'PRECISION': 'bf16'}}), model)
    # the rest of the fast path does not depend on bf16: it builds, and so does int8 (AVX2)
    assert TorchRunner(model).graphs is not None
    assert TorchRunner(model, FastPathOptions(precision='int8')).model is not model


def test_int8_is_refused_without_avx2(small_car_network, cpu):
    model, _ = small_car_network
    cpu(avx512_bf16=True)
    with pytest.raises(ValueError, match=r'TEST.FAST_PATH.PRECISION int8: int8 on this CPU \(.*: no AVX2\) has no '
                                         r'int8 dot products .*; set TEST.FAST_PATH.PRECISION fp32'):
        TorchRunner(model, FastPathOptions(precision='int8'))


@pytest.mark.parametrize('flags', [dict(avx512_bf16=True, avx2=True), dict(amx_tile=True, avx2=True)])
def test_native_bf16_and_int8_build_as_before(small_car_network, cpu, flags):
    """AVX512-BF16 or AMX: bf16 builds; AVX2 without VNNI: int8 builds (VNNI only makes it faster)."""
    model, _ = small_car_network
    cpu(**flags)
    bf16 = TorchRunner(model, FastPathOptions(precision='bf16'))
    int8 = TorchRunner(model, FastPathOptions(precision='int8'))
    assert bf16.options.bf16 and bf16.graphs is None and int8.model is not model and int8.graphs is None


def test_int8_without_vnni_builds_with_a_warning_of_its_cost(small_car_network, cpu, caplog):
    """AVX2 without VNNI: int8 is not emulated, but slower than fp32 on the small configs there: a warning."""
    model, _ = small_car_network
    cpu(avx2=True)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot'):
        assert TorchRunner(model, FastPathOptions(precision='int8')).model is not model
    assert [r.levelno for r in caplog.records] == [logging.WARNING]
    assert 'PRECISION int8 on this CPU' in caplog.text and 'no VNNI' in caplog.text
    assert '2.2x-3.4x slower' in caplog.text
    caplog.clear()
    cpu(avx2=True, vnni=True)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot'):
        TorchRunner(model, FastPathOptions(precision='int8'))
        TorchRunner(model)
    assert not caplog.records


def test_allow_emulated_runs_them_anyway(small_car_network, cpu):
    """The override of code that measures the emulated cost (tools/bench/bench_tracker.py), not a config key."""
    model, _ = small_car_network
    cpu()
    runner = TorchRunner(model, FastPathOptions(precision='bf16'), allow_emulated=True)
    assert runner.options.bf16 and runner._in_bf16('neck')


def test_only_the_cpu_is_checked(cpu):
    cpu()
    logger = logging.getLogger('pcdet_sot.test_cpu_features')
    assert check_precision('cuda', 'bf16', logger) is None and check_precision('cuda', 'int8', logger) is None
    with pytest.raises(EmulatedOnThisCpu, match='TEST.FAST_PATH.PRECISION bf16'):
        check_precision('cpu', 'bf16', logger)
    assert check_precision('cpu', 'fp32', logger) is None


def test_training_autocast_falls_back_to_fp32_with_a_warning(cpu, caplog):
    logger = logging.getLogger('pcdet_sot.test_cpu_features')
    cpu(avx2=True)
    with caplog.at_level(logging.WARNING, logger='pcdet_sot'):
        assert training_autocast(torch.device('cpu'), True, logger) is False
    assert [r.levelno for r in caplog.records] == [logging.WARNING]
    assert ('--use_amp / OPTIMIZATION.USE_AMP: bf16 on this CPU' in caplog.text and 'is emulated, about 10x slower'
            in caplog.text and 'training runs in fp32 instead' in caplog.text), caplog.text
    caplog.clear()
    assert training_autocast(torch.device('cuda', 0), True, logger) is True   # fp16 on CUDA: not checked
    assert training_autocast(torch.device('cpu'), False, logger) is False
    cpu(amx_tile=True)
    assert training_autocast(torch.device('cpu'), True, logger) is True
    assert not caplog.records
