import logging
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
# the tools import their shared modules (tool_utils; bench_report beside the benchmarks); tests load tools
sys.path[:0] = [str(REPO_ROOT / 'tools'), str(REPO_ROOT / 'tools' / 'bench')]

from tool_utils import KITTI_TRAINING as KITTI_TRACKING, SHARED_DATA  # noqa: E402


@pytest.fixture(scope='session')
def kitti_root():
    """The real KITTI tracking training folder of ../shared/data (skips when absent)."""
    if not (KITTI_TRACKING / 'label_02').is_dir():
        pytest.skip(f'real KITTI tracking data not found at {KITTI_TRACKING} '
                    f'(set PCDET_SOT_SHARED_DATA to the folder holding kitti_tracking/)')
    return KITTI_TRACKING


@pytest.fixture(scope='session')
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.skip(f'../shared/data not found at {SHARED_DATA}')
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _package_logger_propagates():
    """Let the ``pcdet_sot`` logger reach ``caplog`` in every test.

    A tool's ``create_logger`` (also when a module-scoped fixture runs a tool) stops
    propagation so a run prints each line once; left in place it would hide the library's
    warnings from ``caplog`` in later tests. Handlers a test adds are removed afterwards.
    """
    logger = logging.getLogger('pcdet_sot')
    handlers, level = list(logger.handlers), logger.level
    logger.propagate = True
    yield
    for handler in list(logger.handlers):
        if handler not in handlers:
            logger.removeHandler(handler)
            handler.close()
    logger.setLevel(level)
    logger.propagate = True


@pytest.fixture(scope='module')
def small_car_network():
    """The small PillarTrack Car config's network (random weights, its untrained layers randomised
    too, seeds 0 and 2) and its PairProcessor: the fast-path tests' network."""
    import torch

    from pcdet_sot.config import cfg_from_yaml_file
    from pcdet_sot.inference.parity import randomize_untrained_layers
    from pcdet_sot.tracking.builder import build_model, build_processor

    cfg = cfg_from_yaml_file('cfgs/synthetic_models/pillartrack_small_car.yaml')
    torch.manual_seed(0)
    model = randomize_untrained_layers(build_model(cfg, None, torch.device('cpu')), seed=2)
    return model, build_processor(cfg.DATA_CONFIG)


@pytest.fixture
def native_bf16(monkeypatch):
    """This CPU counted as having AVX512-BF16 (pcdet_sot.utils.cpu_features), so that PRECISION bf16 builds:
    for tests of what bf16 computes, not of its speed, also on CPUs that would emulate it."""
    import torch

    monkeypatch.setattr(torch.cpu, '_is_avx512_bf16_supported', lambda: True)
