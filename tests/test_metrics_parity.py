"""Our Success / Precision against Open3DSOT's utils/metrics.py (TorchSuccess / TorchPrecision,
loaded from ../shared/reference): equal away from the thresholds, and the exact-decimal ties
that the metrics docstring lists."""
import numpy as np
import pytest
import torch

from pcdet_sot.tracking.metrics import (PRECISION_THRESHOLDS, SUCCESS_THRESHOLDS, precision_auc, precision_curve,
                                        success_auc, success_curve)
from reference_pcdet import load_open3dsot_metrics


@pytest.fixture(scope='module')
def o3d():
    return load_open3dsot_metrics()


def their_number(metric, values):
    metric.update(values)
    return float(metric.compute())


def away_from_thresholds(values, thresholds, gap=1e-4):
    """Values further than ``gap`` from every threshold, where float32 rounding cannot flip a count."""
    near = np.abs(values[:, None] - thresholds[None, :]).min(axis=1) < gap
    return values[~near]


@pytest.mark.parametrize('seed', range(5))
def test_random_frames_agree_with_open3dsot(o3d, seed):
    rng = np.random.default_rng(seed)
    size = int(rng.integers(1, 3000))
    ious = away_from_thresholds(np.concatenate([rng.uniform(0, 1, size), np.zeros(size // 10)]), SUCCESS_THRESHOLDS)
    ious = np.concatenate([ious, [0.0, 1.0]])  # the first frame of a tracklet, a total loss
    distances = away_from_thresholds(rng.exponential(0.6, size), PRECISION_THRESHOLDS)
    # Open3DSOT feeds torch.tensor(list of floats): float32
    theirs_success = their_number(o3d.TorchSuccess(), torch.tensor(ious.tolist()))
    theirs_precision = their_number(o3d.TorchPrecision(), torch.tensor(distances.tolist()))
    assert 0 < theirs_success < 100 and 0 < theirs_precision < 100
    assert success_auc(ious) == pytest.approx(theirs_success, abs=1e-4)  # their float32 trapezoid
    assert precision_auc(distances) == pytest.approx(theirs_precision, abs=1e-4)
    # the same frame counts at every threshold (their fractions are float32)
    their_counts = o3d.TorchSuccess().value(torch.tensor(ious.tolist())).double().numpy() * len(ious)
    np.testing.assert_array_equal(np.round(success_curve(ious)[1] * len(ious)), np.round(their_counts))
    their_counts = o3d.TorchPrecision().value(torch.tensor(distances.tolist())).double().numpy() * len(distances)
    np.testing.assert_array_equal(np.round(precision_curve(distances)[1] * len(distances)), np.round(their_counts))


def missed_ties(o3d, dtype):
    """Indices k where a value of exactly the k-th decimal threshold does not count for Open3DSOT."""
    success, precision = o3d.TorchSuccess(), o3d.TorchPrecision()
    missed_success = [k for k in range(21)
                      if success.value(torch.tensor([k / 20], dtype=dtype))[k] != 1]
    missed_precision = [k for k in range(21)
                        if precision.value(torch.tensor([k / 10], dtype=dtype))[k] != 1]
    return missed_success, missed_precision


def test_exact_decimal_ties_open3dsot_misses_what_the_docstring_says(o3d):
    import pcdet_sot.tracking.metrics as metrics

    # ours: every decimal counts at its own threshold
    for k in range(21):
        assert success_curve([k / 20])[1][k] == 1 and precision_curve([k / 10])[1][k] == 1
    doc = ' '.join(metrics.__doc__.split())
    as_text = lambda ks, step: ', '.join(f'{k * step:.2f}'.rstrip('0').rstrip('.') for k in ks)  # noqa: E731
    success32, precision32 = missed_ties(o3d, torch.float32)
    assert success32 == [9] and precision32 == []
    assert 'it misses the Success threshold 0.45' in doc and 'and no Precision threshold' in doc
    success64, precision64 = missed_ties(o3d, torch.float64)
    assert f'misses the Success thresholds {as_text(success64, 0.05)} and the Precision thresholds ' \
           f'{as_text(precision64, 0.1)} m' in doc
