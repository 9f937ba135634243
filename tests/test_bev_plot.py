"""BEV figures keep the truth and the model's box in view (pcdet_sot/tracking/bev_plot.py)."""
import numpy as np
import pytest

from pcdet_sot.tracking.bev_plot import panel_window, plot_tracklet_bev
from pcdet_sot.utils.box_utils import boxes_to_corners_3d


def _inside(window, box):
    cx, cy, half = window
    corners = boxes_to_corners_3d(np.asarray(box, np.float64).reshape(1, 7))[0, :4, :2]
    return bool(np.all(np.abs(corners - [cx, cy]) <= half))


def test_the_window_holds_the_truth_and_the_model_box_whole():
    truth = np.array([60.0, 3.0, -1.0, 4.0, 1.8, 1.5, 0.4])
    model = np.array([61.0, 2.0, -1.0, 4.0, 1.8, 1.5, 1.2])
    window = panel_window(np.stack([truth, model]), min_half=3.0)
    assert _inside(window, truth) and _inside(window, model)
    far_model = model.copy()
    far_model[:2] = [20.0, -10.0]  # 40 m away: still whole in the panel (no cap)
    window = panel_window(np.stack([truth, far_model]), min_half=3.0)
    assert _inside(window, truth) and _inside(window, far_model)
    assert window[2] >= 3.0


def test_a_stuck_baseline_does_not_push_the_truth_off_the_panel(tmp_path, monkeypatch):
    pytest.importorskip('matplotlib')
    frames = 100
    truth = np.zeros((frames, 7))
    truth[:, 0] = np.linspace(0.0, 60.0, frames)
    truth[:, 3:6] = [4.0, 1.8, 1.5]
    model = truth.copy()
    model[:, 1] += 0.3
    stuck = np.repeat(truth[:1], frames, axis=0)  # the previous-box baseline stays at the start
    scans = [np.zeros((1, 4), np.float32)] * frames
    limits = []
    import matplotlib.axes

    real_xlim = matplotlib.axes.Axes.set_xlim
    monkeypatch.setattr(matplotlib.axes.Axes, 'set_xlim',
                        lambda self, *a, **k: (limits.append(a), real_xlim(self, *a, **k))[1])
    out = plot_tracklet_bev(tmp_path / 'bev.png', scans, truth, {'PillarTrack': model, 'previous': stuck}, [0, 99])
    assert out.is_file()
    lo, hi = [a for a in limits if len(a) == 2][-1]  # the last panel's (frame 99) own call
    assert lo <= truth[99, 0] - 2.0 and hi >= truth[99, 0] + 2.0 and hi - lo < 30.0
    with pytest.raises(KeyError, match='keep_in_view'):
        plot_tracklet_bev(tmp_path / 'x.png', scans, truth, {'PillarTrack': model}, [0], keep_in_view=['SMAT'])


def test_panels_have_metre_axes_the_sensor_and_each_trackers_iou(tmp_path, monkeypatch):
    pytest.importorskip('matplotlib')
    import matplotlib.figure

    from pcdet_sot.utils.iou3d import boxes_iou3d

    frames = 10
    truth = np.zeros((frames, 7))
    truth[:, 0] = np.linspace(2.0, 40.0, frames)   # near the sensor first, 40 m away at the end
    truth[:, 3:6] = [4.0, 1.8, 1.5]
    model = truth.copy()
    model[:, 0] += 0.6
    stuck = np.repeat(truth[:1], frames, axis=0)
    figures = []
    real_savefig = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, 'savefig',
                        lambda self, *a, **k: (figures.append(self), real_savefig(self, *a, **k))[1])
    plot_tracklet_bev(tmp_path / 'bev.png', [np.zeros((1, 4), np.float32)] * frames, truth,
                      {'PillarTrack': model, 'previous': stuck}, [0, 9])
    (fig,) = figures
    for ax, pos in zip(fig.axes, [0, 9]):
        assert '(m' in ax.get_xlabel() and '(m)' in ax.get_ylabel()
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        for name, boxes in (('PillarTrack', model), ('previous', stuck)):
            iou = float(boxes_iou3d(boxes[pos:pos + 1], truth[pos:pos + 1])[0])
            assert any(text.startswith(f'{name} (IoU {iou:.2f}') for text in labels), (labels, iou)
        sensor = [text for text in labels if text.startswith('sensor')]
        assert len(sensor) == 1
    first, last = ([t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes)
    assert 'sensor (origin)' in first                              # 2 m from it: on the panel
    assert any(t.startswith('sensor (origin): 40 m this way') for t in last)   # off the panel: pointed at
