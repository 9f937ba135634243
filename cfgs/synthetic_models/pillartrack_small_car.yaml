# PillarTrack Car, small: 0.2 m pillars (32 x 32 map, 8 x 8 head tokens) on the synthetic KITTI-layout data.
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_car.yaml
DATA_CONFIG:
  DATA_PATH: data/synthetic_kitti/training
  # The synthetic labeller annotates objects no ray reaches (KITTI's annotators label what they
  # see), so as on nuScenes a test tracklet needs a LiDAR point in its first box.
  EVAL_MIN_FIRST_BOX_POINTS: 1
  DATA_PROCESSOR:
    VOXEL_SIZE: [0.2, 0.2, 4.0]
    MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  BATCH_SIZE_PER_GPU: 8
  NUM_EPOCHS: 20
  LR: 0.0005
  DECAY_STEP_LIST: [16, 19]
