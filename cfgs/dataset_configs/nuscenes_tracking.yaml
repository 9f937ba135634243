# nuScenes tracking (keyframes of LIDAR_TOP, tracklets by instance) through nuscenes-devkit
# (pip install -e .[nuscenes]). DATA_PATH holds the VERSION folder of JSON tables, samples/ and
# maps/ (the devkit layout). Values are Car's; the model configs override CATEGORY and ranges.
DATASET: NuScenesTrackingDataset
DATA_PATH: data/nuscenes         # relative to the repository root unless absolute
VERSION: v1.0-trainval           # v1.0-mini: the splits train / val are mini_train / mini_val
CATEGORY: car                    # car / pedestrian / truck / trailer / bus (all: the five)
DATA_SPLIT: {train: train, test: val}   # official scene splits (create_splits_scenes: 700 / 150)
# SCENES: {train: [scene-0061, ...], val: [...]}   # optional: replaces the official split lists

# global: points sensor -> ego -> global, boxes as annotated (as Open3DSOT; static objects keep
# their coordinates). sensor: boxes global -> ego -> sensor of each keyframe (get_sample_data).
COORDINATE_FRAME: global
EVAL_MIN_FIRST_BOX_POINTS: 1     # test tracklets need >= 1 LiDAR point (num_lidar_pts) in the first box

# The paper's nuScenes Car search area is [-3.2, -3.2, -5, 3.2, 3.2, 3] with [0.075, 0.075, 8] m
# pillars: 6.4 / 0.075 = 85.33 pillars. OpenPCDet's round() makes that 85 pillars starting at
# -3.2, i.e. the range below (the pillarizer here needs a whole number of pillars).
POINT_CLOUD_RANGE: [-3.2, -3.2, -5.0, 3.175, 3.175, 3.0]
NUM_POINT_FEATURES: 4            # x, y, z, intensity (the ring index of the .pcd.bin is dropped)

# Training pairs (keyframes are 0.5 s apart)
SEARCH_OFFSET: [1.6, 1.6]        # range / 4
TEMPLATE_FRAME_RANGE: 5
TEMPLATE_SCALE: 1.0
TEMPLATE_OFFSET: 0.0
RESAMPLE_POINTS_THRESHOLD: 20
CROP_CACHE:                      # training: per-object regions as small .npy files instead of whole scans
  ENABLED: False
  PATH: output/crop_cache/nuscenes_v1.0-trainval_global   # keyed by instance index: one folder per VERSION and COORDINATE_FRAME

DATA_AUGMENTOR:                  # search area only, training only
  DISABLE_AUG_LIST: []
  AUG_CONFIG_LIST:
    - NAME: random_flip_y
      PROBABILITY: 0.5
    - NAME: random_rotation
      ROT_RANGE: [-0.78539816, 0.78539816]
    - NAME: random_scaling
      SCALE_RANGE: [0.95, 1.05]

DATA_PROCESSOR:
  VOXEL_SIZE: [0.075, 0.075, 8.0]
  MAX_POINTS_PER_VOXEL: 32
  MAX_NUMBER_OF_VOXELS: {train: 10240, test: 10240}
