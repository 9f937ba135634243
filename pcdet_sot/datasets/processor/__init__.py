from pcdet_sot.datasets.processor.augment import AUGMENTOR_KEYS, SearchAugmentor
from pcdet_sot.datasets.processor.crop_cache import CropCache
from pcdet_sot.datasets.processor.crop import (boxes_from_search_frame, boxes_to_search_frame, crop_axis_aligned,
                                               crop_search, crop_template, enlarge_box, search_center_of)
from pcdet_sot.datasets.processor.pillarize import PILLARIZE_KEYS, Pillarizer, compute_grid_size, data_info_from_config

__all__ = ['AUGMENTOR_KEYS', 'PILLARIZE_KEYS', 'SearchAugmentor', 'CropCache', 'Pillarizer', 'compute_grid_size',
           'data_info_from_config', 'crop_template',
           'crop_search', 'crop_axis_aligned', 'enlarge_box', 'search_center_of', 'boxes_to_search_frame',
           'boxes_from_search_frame']
