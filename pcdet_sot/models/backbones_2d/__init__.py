from .pvt_v2 import PVTv2Siamese

__all__ = {
    'PVTv2Siamese': PVTv2Siamese,
}
