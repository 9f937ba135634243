# KITTI tracking (training folder layout: velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt).
# Per-class files (kitti_tracking_{car,ped,van,cyc}.yaml) start from this one; the values here are Car's.
DATASET: KittiTrackingDataset
DATA_PATH: data/kitti_tracking/training     # relative to the repository root unless absolute
CATEGORY: Car                               # Car / Pedestrian / Van / Cyclist / All

SPLITS:                                     # split -> sequence numbers
  train: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]
  val: [17, 18]
  test: [19, 20]
DATA_SPLIT: {train: train, test: test}      # which split build_dataloader uses per mode
EVAL_MIN_FIRST_BOX_POINTS: 0                # 0: every test tracklet (KITTI protocol); nuScenes uses 1

# Search area: x, y relative to the search centre; z absolute (LiDAR frame) with SEARCH_FRAME_Z
# absolute, or relative to the previous box's z with previous_box (training pairs: the ground
# truth's z, jittered by SEARCH_OFFSET's z).
# The template (box-canonical frame) is pillarized on the same grid.
POINT_CLOUD_RANGE: [-3.2, -3.2, -3.0, 3.2, 3.2, 1.0]
SEARCH_FRAME_Z: absolute
NUM_POINT_FEATURES: 4

# Training pairs
SEARCH_OFFSET: [1.6, 1.6]       # search centre = GT centre + U(+-offset) in x, y (range / 4)[, z]
TEMPLATE_FRAME_RANGE: 5         # template frame drawn within +-5 frames of the search frame
TEMPLATE_SCALE: 1.0             # template crop box = size * scale + offset
TEMPLATE_OFFSET: 0.0
RESAMPLE_POINTS_THRESHOLD: 20   # redraw pairs whose template or search has <= 20 points or pillars
SEARCH_OFFSET_DRAW:             # pcdet_sot/datasets/pair_sampling.py
  MODE: uniform                 # uniform: U(+-SEARCH_OFFSET); displacement: the train labels' box displacements
  GAP_WEIGHTS: [0.9, 0.1]       # displacement: P(k = 1, 2): the box k labelled frames earlier is the search centre
  JITTER: [0.1, 0.1]            # displacement: + U(+-jitter) in x, y[, z]
HARD_CASE_WEIGHTS:              # sampling weight of a frame whose box is far / occluded / truncated (1: off)
  FAR: 1.0                      # farther than FAR_RANGE metres (x-y)
  OCCLUDED: 1.0                 # KITTI occluded >= 1
  TRUNCATED: 1.0                # KITTI truncated >= 1
  FAR_RANGE: 40.0
CROP_CACHE:                     # training: per-object regions as small .npy files instead of whole scans
  ENABLED: False
  PATH: output/crop_cache/kitti_tracking   # relative to the repository root unless absolute

DATA_AUGMENTOR:                 # search area only, training only
  DISABLE_AUG_LIST: []
  AUG_CONFIG_LIST:
    - NAME: random_flip_y
      PROBABILITY: 0.5
    - NAME: random_rotation
      ROT_RANGE: [-0.78539816, 0.78539816]
    - NAME: random_scaling
      SCALE_RANGE: [0.95, 1.05]

DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 4.0]
  MAX_POINTS_PER_VOXEL: 32
  MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
