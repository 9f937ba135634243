"""The online tracker: one object, one new scan at a time.

    tracker.init(points, box)       # first scan and the object's box in it
    box = tracker.track(points)     # each later scan -> the predicted box (7,)

Per step (docs/architecture.md, SPEC "Tracker step"):

1. template: canonical points (``crop_template``) of the reference boxes chosen by the
   template mode: ``first`` (the first frame with its given box), ``previous`` (the previous
   frame cropped by the previous prediction), ``first_and_previous`` (both stacked) or
   ``all`` (the first crop and the latest ``max_templates - 1``: config key
   ``TEST.MAX_TEMPLATES``, default :data:`DEFAULT_MAX_TEMPLATES`);
2. search area: ``crop_search`` around the motion model's guess of the centre (x, y; z
   absolute): the previous predicted centre with ``motion_model='none'`` (the paper's
   protocol), moved by the estimated velocity with ``'constant_velocity'``
   (:mod:`pcdet_sot.tracking.motion`);
3. the network predicts a box in the search frame; it is shifted back by the search centre
   and given the first frame's size.

Scans must have the config's ``DATA_CONFIG.NUM_POINT_FEATURES`` columns, of a floating-point
dtype (an integer array is refused, naming its dtype). Points with a NaN or
inf in any column are dropped before anything else (init and track alike); how many is in
:attr:`OnlineTracker.last_dropped_points` (the latest scan) and
:attr:`OnlineTracker.dropped_points` (since ``init``), and the first scan of a tracklet with
such points logs a warning, as does an ``init`` box that holds no point. A failed ``init`` leaves
the tracker as it was.

The head's foreground score of the chosen query is kept in :attr:`OnlineTracker.last_score`
(None when the network was not run). Fallbacks, each recorded in :attr:`OnlineTracker.last_status`: the previous box is kept when
the search area has no points (``'empty_search'``), when the template has no points
(``'empty_template'``) or when the head finds no foreground (``'no_foreground'``); with a
``constant_velocity`` motion model the box then coasts at the estimated velocity instead. A crop by
a predicted box that holds no points is not added to the templates: the previous-frame part
of the template then stays the latest crop that had points.

Memory stays bounded on an endless run: a tracker keeps the first crop and only the later crops
its template mode stacks (none for ``first``, the latest for ``previous`` and
``first_and_previous``, at most ``max_templates - 1`` for ``all``).

:func:`track_batch` advances several trackers with one network call; ``tracker.track`` is
``track_batch([tracker], [points])[0]``. It checks each distinct scan once however many
trackers share it: the way to track every object a detector hands over in a scan.

The network runs through a runner (:class:`pcdet_sot.inference.runner.TorchRunner` with the
``TEST.FAST_PATH`` options by default, or the ONNX Runtime one); a tracker keeps the template
features the runner returns while :meth:`OnlineTracker.template_key` stays the same.
"""
import logging
from collections import Counter, deque

import numpy as np

from ..datasets.processor.crop import ScanIndex, boxes_from_search_frame
from ..inference.runner import TorchRunner
from ..utils.box_utils import check_box
from .motion import build_motion_model

TEMPLATE_MODES = ('first', 'previous', 'first_and_previous', 'all')
STATUS_OK = 'ok'
FALLBACKS = ('empty_search', 'empty_template', 'no_foreground')
LOGGER = logging.getLogger(__name__)
DEFAULT_MAX_TEMPLATES = 16  # template mode 'all': crops stacked at most (TEST.MAX_TEMPLATES)
# track_batch indexes a scan (ScanIndex) that at least this many trackers share: indexing the
# real scan costs about as much as 4 of its whole-scan crops, and each tracker crops it twice
INDEX_MIN_TRACKERS = 4


def point_columns(num_features):
    """The column names of a scan with ``num_features`` columns, for messages."""
    names = ['x', 'y', 'z', 'intensity'][:num_features]
    return ', '.join(names + [f'feature {i}' for i in range(4, num_features)])


def clean_points(points, num_features):
    """``points`` as float32 (N, num_features) with the rows holding a NaN or inf (any column)
    dropped; returns ``(points, number of rows dropped)``. Raises on a wrong shape or a dtype that
    is not floating-point (integer coordinates have lost the centimetres the network reads)."""
    points = np.asarray(points)
    if not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be floating-point [{point_columns(num_features)}] in metres (float32), got "
                         f"dtype {points.dtype}: integer coordinates are whole metres, or the file was read with the "
                         f"wrong dtype; if they are metres, pass points.astype(np.float32)")
    points = points.astype(np.float32, copy=False)
    if points.ndim != 2 or points.shape[1] != num_features:
        raise ValueError(f"points must be (N, {num_features}): [{point_columns(num_features)}] as the config's "
                         f"DATA_CONFIG.NUM_POINT_FEATURES = {num_features} says, got shape {points.shape}")
    finite = np.isfinite(points)
    if finite.all():   # the common case: one pass (a float64 sum of the scan takes 2.5x as long)
        return points, 0
    finite = finite.all(axis=1)
    dropped = int(points.shape[0] - np.count_nonzero(finite))
    return (points[finite] if dropped else points), dropped


class OnlineTracker:
    """Tracks one object with a tracker network (eval mode) and its data processor.

    Args:
        model: a ``Tracker3DTemplate`` (see :func:`pcdet_sot.models.build_network`).
        processor: the :class:`~pcdet_sot.datasets.processor.pair.PairProcessor` of the
            model's DATA_CONFIG (``pcdet_sot.tracking.builder.build_processor``): its crops,
            ``prepare_sample`` and ``collate_batch``, as in training.
        template_mode: one of :data:`TEMPLATE_MODES`.
        device: torch device of the network (default: the device of its parameters).
        runner: what runs the network (``predict(samples, template_keys, template_caches)``,
            see :class:`~pcdet_sot.inference.runner.TorchRunner`); default a TorchRunner of
            ``model`` with the default fast path. With a runner, ``model`` may be None.
        motion_model: a name of :data:`~pcdet_sot.tracking.motion.MOTION_MODELS`: where the
            search area is centred and where a fallback frame puts the box.
        max_templates: template mode ``all`` stacks at most this many crops (the first and the
            latest ``max_templates - 1``); the other modes need at most two.
    """

    def __init__(self, model, processor, template_mode='first_and_previous', device=None, runner=None,
                 motion_model='none', max_templates=DEFAULT_MAX_TEMPLATES):
        if template_mode not in TEMPLATE_MODES:
            raise ValueError(f"unknown template mode '{template_mode}'; valid: {', '.join(TEMPLATE_MODES)}")
        if isinstance(max_templates, bool) or not isinstance(max_templates, int) or max_templates < 2:
            raise ValueError(f"max_templates (TEST.MAX_TEMPLATES) must be an int >= 2 (the first crop and at "
                             f"least one later one), got {max_templates!r}")
        if model is None and runner is None:
            raise ValueError('OnlineTracker needs a model or a runner')
        self.runner = runner if runner is not None else TorchRunner(model, device=device)
        self.model = model.eval() if model is not None else None
        self.processor = processor
        self.template_mode = template_mode
        self._num_later = {'first': 0, 'all': max_templates - 1}.get(template_mode, 1)
        self.motion = build_motion_model(motion_model)
        self.device = getattr(self.runner, 'device', None)
        self.template_cache = None
        self.last_status = None
        self.last_score = None
        self.last_dropped_points = 0
        self.dropped_points = 0
        self._first_template = None
        self._later = deque(maxlen=self._num_later)  # (crop id, points) of the later crops kept
        self.prev_box = None
        self.size = None

    # -- the public API -----------------------------------------------------------------------
    def init(self, points, box):
        """Start tracking the object ``box`` (7,) in the scan ``points`` (N, C); on an error
        the tracker is left as it was."""
        box = check_box(box)
        points, dropped = self._clean(points)
        first_template = self._crop_template(points, box)
        if len(first_template) == 0:
            LOGGER.warning(f'tracker.init: the box {np.round(box, 2).tolist()} holds 0 of the scan\'s {len(points)} '
                           f'points: no template, so the box is kept (last_status \'empty_template\') until a later '
                           f'box holds points')
        self.dropped_points = 0
        self._count_dropped(dropped)
        self.size = box[3:6].copy()
        self.prev_box = box.copy()
        self.motion.reset()
        self._first_template = first_template
        self._later.clear()
        self._next_serial = 1  # crop ids, for template_key (the first crop is 0)
        self.template_cache = None
        self.last_status = STATUS_OK
        self.last_score = None
        return box.copy()

    def track(self, points):
        """Predict the box (7,) in the next scan ``points`` (N, C)."""
        return track_batch([self], [points])[0]

    # -- the steps, used by track_batch -------------------------------------------------------
    def _clean(self, points):
        return clean_points(points, self.processor.num_point_features)

    def _count_dropped(self, dropped):
        if dropped and not self.dropped_points:
            LOGGER.warning(f'{dropped} points with NaN or inf values dropped from a scan (counted in '
                           f'tracker.last_dropped_points / dropped_points; later scans of this tracklet not logged)')
        self.last_dropped_points = dropped
        self.dropped_points += dropped

    def _crop_template(self, points, box):
        return self.processor.crop_template(points, box)

    def _template_parts(self):
        """``[(crop id, points)]`` of the crops the template mode stacks for the next step."""
        first = (0, self._first_template)
        if self.template_mode == 'previous':
            parts = list(self._later)[-1:] or [first]
        else:  # first: no later crops are kept; first_and_previous: the latest; all: the latest n - 1
            parts = [first] + list(self._later)
        return [(i, p) for i, p in parts if len(p)]

    def template_points(self):
        """The stacked canonical template points for the next step ``(M, C)``."""
        parts = self._template_parts()
        if not parts:
            first = self._first_template
            return np.zeros((0, first.shape[1]), dtype=first.dtype)
        return np.concatenate([p for _, p in parts], axis=0)

    def template_key(self):
        """Which crops make up the next template: equal keys mean equal template points (always
        in mode ``first``; in ``first_and_previous`` until a previous crop has points)."""
        return tuple(i for i, _ in self._template_parts())

    def search_center(self):
        """World offset of the search frame around the motion model's guess (PairProcessor.search_center)."""
        return self.processor.search_center(self.motion.predict(self.prev_box)[:3])

    def prepare(self, points, dropped=0):
        """The network sample for ``points`` (cleaned by :func:`clean_points`, ``dropped`` rows
        removed; an array or a :class:`~pcdet_sot.datasets.processor.crop.ScanIndex` of it), or
        None when a fallback applies (status set). The search crop and then :meth:`finish`'s
        template crop are made from a ScanWindow of the search area (the same points)."""
        if self.prev_box is None:
            raise RuntimeError('call tracker.init(points, box) before tracker.track(points)')
        self._count_dropped(dropped)
        self._pending_points = points
        self.last_score = None
        template = self.template_points()
        if len(template) == 0:
            self.last_status = 'empty_template'
            return None
        center = self.search_center()
        # the new template (finish) lies in the search area: it is cropped from the area's rows,
        # which the search crop came from in the same pass
        self._pending_points = self.processor.search_window(points, center, self.size)
        search = self._pending_points.first_crop
        if len(search) == 0:
            self.last_status = 'empty_search'
            return None
        return self.processor.prepare_sample(template, search, self.size.copy(), center,
                                             search_heading=self.prev_box[6])

    def finish(self, pred_box=None, has_foreground=False, score=None):
        """Turn the network output (search frame) into the world box and update the templates."""
        points = self._pending_points
        self._pending_points = None
        self.last_score = None if score is None else float(score)
        if pred_box is None:
            box = self.motion.predict(self.prev_box)
        elif not has_foreground:
            self.last_status = 'no_foreground'
            box = self.motion.predict(self.prev_box)
        else:
            self.last_status = STATUS_OK
            box = boxes_from_search_frame(pred_box, self.search_center())[0]
            box[3:6] = self.size
        crop = self._crop_template(points, box)
        if len(crop) and self._num_later:
            self._later.append((self._next_serial, crop))
            self._next_serial += 1
        self.motion.update(self.prev_box, box)
        self.prev_box = box
        return box.copy()


def track_batch(trackers, points_list):
    """Advance every tracker by one scan, one network call per chunk of trackers; returns their boxes.

    All trackers must share one network (and runner settings) and processor. A scan that
    :data:`INDEX_MIN_TRACKERS` or more of them share is indexed once
    (:class:`~pcdet_sot.datasets.processor.crop.ScanIndex`): the crops are the same rows.
    With the runner's ``TEST.FAST_PATH.BATCH_THREADS``, the trackers are split into that many
    chunks that crop, run their network call and update at once, each on its own thread (the
    same boxes); the scans are checked before any chunk starts, and an error in one chunk is
    raised once every chunk has ended, the others' trackers having moved.
    """
    if len(trackers) != len(points_list):
        raise ValueError(f'{len(trackers)} trackers but {len(points_list)} scans')
    if not trackers:
        return []
    model, processor, runner = trackers[0].model, trackers[0].processor, trackers[0].runner
    if any(t.model is not model or t.processor is not processor
           or t.runner.signature() != runner.signature() for t in trackers):
        raise ValueError('track_batch needs trackers that share one model and processor (and runner settings)')
    if any(t.prev_box is None for t in trackers):
        raise RuntimeError('call tracker.init(points, box) before tracker.track(points)')
    sharing = Counter(id(p) for p in points_list)
    by_scan = {}   # every scan checked (once, however many trackers share it) before any tracker moves
    for t, p in zip(trackers, points_list):
        if id(p) not in by_scan:
            points, dropped = t._clean(p)
            # the crops of a shared scan test only the points near each window
            by_scan[id(p)] = (ScanIndex(points) if sharing[id(p)] >= INDEX_MIN_TRACKERS else points), dropped
    cleaned = [by_scan[id(p)] for p in points_list]
    if runner.batch_threads is None:
        return _step_trackers(0, len(trackers), trackers, cleaned)
    # each chunk of trackers crops, runs the network and updates on its own thread (BATCH_THREADS)
    return [box for part in runner.batch_threads.map(_step_trackers, len(trackers), trackers, cleaned) for box in part]


def _step_trackers(start, stop, trackers, cleaned):
    """track_batch's step of ``trackers[start:stop]`` on their cleaned scans: one network call."""
    trackers, cleaned = trackers[start:stop], cleaned[start:stop]
    runner, processor = trackers[0].runner, trackers[0].processor
    samples = [t.prepare(p, dropped) for t, (p, dropped) in zip(trackers, cleaned)]
    active = [i for i, s in enumerate(samples) if s is not None]
    preds = {}
    if active:
        stepping = [trackers[i] for i in active]
        boxes, fg, scores, caches = runner.predict([samples[i] for i in active],
                                                   [t.template_key() for t in stepping],
                                                   [t.template_cache for t in stepping],
                                                   collate=processor.collate_batch)
        for row, (i, tracker) in enumerate(zip(active, stepping)):
            tracker.template_cache = caches[row]
            preds[i] = (boxes[row], bool(fg[row]), float(scores[row]))
    return [tracker.finish(*preds[i]) if i in preds else tracker.finish(None) for i, tracker in enumerate(trackers)]
