"""pcdet_sot: OpenPCDet-style LiDAR 3D single-object tracking (PillarTrack, SMAT)."""
from .utils.threads import set_default_wait_policy
from .version import __version__

set_default_wait_policy()  # before torch loads OpenMP (pcdet_sot/utils/threads.py)

__all__ = ['__version__', 'build_tracker']


def build_tracker(cfg_file, ckpt, device=None, template_mode=None, set_cfgs=None, backend=None):
    """An online tracker from a model config and a checkpoint: ``tracker.init(points, box)``,
    then ``box = tracker.track(points)`` per new scan (see pcdet_sot/tracking/builder.py);
    ``backend='onnx'`` runs the network through ONNX Runtime.
    Imported lazily so that ``import pcdet_sot`` stays light."""
    from .tracking.builder import build_tracker as _build_tracker
    return _build_tracker(cfg_file, ckpt, device=device, template_mode=template_mode, set_cfgs=set_cfgs,
                          backend=backend)
