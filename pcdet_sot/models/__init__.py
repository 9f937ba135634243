"""Networks: one package per module family, each with its ``__all__`` NAME -> class dict."""
from ..registry import get_module


def build_network(model_cfg, data_info):
    """The tracker named by ``model_cfg.NAME`` (TRACKER family).

    ``data_info``: ``point_cloud_range`` (6,), ``voxel_size`` (3,), ``grid_size`` (3,) int and
    ``num_point_features`` (see ``pcdet_sot.datasets.processor.pillarize.data_info_from_config``).
    """
    if 'NAME' not in model_cfg:
        raise KeyError("MODEL config has no NAME (the tracker, e.g. PillarTrack or SMAT)")
    return get_module('TRACKER', model_cfg.NAME)(model_cfg=model_cfg, data_info=data_info)
