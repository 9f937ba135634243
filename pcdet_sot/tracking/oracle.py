"""Oracle runs of the online tracker (``tools/test.py --oracle``): the ground truth put where the
tracker would use its own previous prediction, to split the network's localisation error from drift.

* ``search_at_gt``: every frame's search area is centred on that frame's ground-truth box (its
  centre through the processor's search frame, as the tracker's own guess would be); the
  reference heading (``search_heading``) stays the tracker's previous box's.
* ``template_from_gt``: the later template crops are cut by the ground-truth box of their frame,
  not by the prediction, so each step's template comes from the previous ground-truth box (the
  first crop is the given first box's, as always).

Both may be given. The evaluator (:func:`~pcdet_sot.tracking.evaluator.track_tracklets`) hands an
:class:`OracleTracker` the ground-truth box of the frame before each step
(:meth:`OracleTracker.see_ground_truth`); a step without it is an error. Everything else, the
fallbacks and the box kept at the first frame's size included, is the online tracker's.
"""
from ..utils.box_utils import check_box
from .online_tracker import OnlineTracker

ORACLES = ('search_at_gt', 'template_from_gt')


def check_oracles(oracles):
    """``oracles`` as a tuple of :data:`ORACLES` names (at least one, no repeats)."""
    oracles = tuple(oracles)
    unknown = [o for o in oracles if o not in ORACLES]
    if unknown or not oracles or len(set(oracles)) != len(oracles):
        raise ValueError(f"oracles must be distinct names of {', '.join(ORACLES)}, got {list(oracles)}")
    return oracles


class OracleTracker(OnlineTracker):
    """An :class:`OnlineTracker` that takes the ground truth of each frame (``oracles``: names of
    :data:`ORACLES`); the other arguments are the online tracker's."""

    def __init__(self, *args, oracles, **kwargs):
        super().__init__(*args, **kwargs)
        self.oracles = check_oracles(oracles)
        self._truth = None

    def see_ground_truth(self, box):
        """The ground-truth box (7,) of the scan that the next step gets."""
        self._truth = check_box(box)

    def init(self, points, box):
        self._truth = None
        return super().init(points, box)

    def search_center(self):
        if 'search_at_gt' in self.oracles:
            return self.processor.search_center(self._truth[:3])
        return super().search_center()

    def prepare(self, points, dropped=0):
        if self._truth is None and self.prev_box is not None:
            raise RuntimeError(f"oracle tracker ({', '.join(self.oracles)}): call see_ground_truth(box) with the "
                               f"frame's ground-truth box before each step")
        return super().prepare(points, dropped)

    def _crop_template(self, points, box):
        # init crops the given box; a step's crop (finish) is cut by the frame's ground truth
        if 'template_from_gt' in self.oracles and self._truth is not None:
            box = self._truth
        return super()._crop_template(points, box)

    def finish(self, pred_box=None, has_foreground=False, score=None):
        box = super().finish(pred_box, has_foreground, score)
        self._truth = None   # each step needs its own frame's box
        return box
