"""The one place that imports nuscenes-devkit, so that ``pcdet_sot`` imports without it."""
import functools
import importlib
from types import SimpleNamespace

INSTALL_HINT = ("nuScenes support needs nuscenes-devkit, an optional extra: "
                "pip install -e .[nuscenes]  (or: pip install nuscenes-devkit)")


@functools.lru_cache(maxsize=None)
def require_devkit():
    """The devkit pieces this package uses; a clear ImportError when it is not installed.
    A success is cached (``require_devkit.cache_clear()`` forgets it), a failure is not."""
    try:
        nuscenes = importlib.import_module('nuscenes.nuscenes')
        data_classes = importlib.import_module('nuscenes.utils.data_classes')
        geometry = importlib.import_module('nuscenes.utils.geometry_utils')
        splits = importlib.import_module('nuscenes.utils.splits')
        eval_utils = importlib.import_module('nuscenes.eval.common.utils')
        pyquaternion = importlib.import_module('pyquaternion')
    except ImportError as err:
        raise ImportError(f"{INSTALL_HINT} (import failed: {err})") from err
    return SimpleNamespace(NuScenes=nuscenes.NuScenes, Box=data_classes.Box,
                           LidarPointCloud=data_classes.LidarPointCloud,
                           transform_matrix=geometry.transform_matrix,
                           create_splits_scenes=splits.create_splits_scenes,
                           quaternion_yaw=eval_utils.quaternion_yaw,
                           Quaternion=pyquaternion.Quaternion)
