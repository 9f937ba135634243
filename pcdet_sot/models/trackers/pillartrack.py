"""The registered trackers. Both run the same module graph; they differ by config only."""
from .tracker3d_template import Tracker3DTemplate


class PillarTrack(Tracker3DTemplate):
    """PillarTrack (PE-PFE + PVTv2 [3, 1, 1, 1] + CrossFPN + set-prediction head)."""


class SMAT(Tracker3DTemplate):
    """SMAT, the baseline (PFE + PVTv2 [3, 4, 6, 3] + CrossFPN + set-prediction head)."""
