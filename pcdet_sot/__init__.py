"""pcdet_sot: OpenPCDet-style LiDAR 3D single-object tracking (PillarTrack, SMAT)."""
from .version import __version__

__all__ = ['__version__']
