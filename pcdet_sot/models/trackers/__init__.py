from .pillartrack import SMAT, PillarTrack
from .tracker3d_template import Tracker3DTemplate

__all__ = {
    'Tracker3DTemplate': Tracker3DTemplate,
    'PillarTrack': PillarTrack,
    'SMAT': SMAT,
}
