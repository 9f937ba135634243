# PillarTrack Pedestrian, small: 0.1 m pillars (32 x 32 map) on the synthetic KITTI-layout data.
# The search area is +-1.6 m, not KITTI's +-1.2 m: the synthetic ego drives at 4-13 m/s, so in
# the LiDAR frame a pedestrian moves 0.57 m per scan (median; 0.98 m at the 99th percentile)
# against about 0.15 m in KITTI's pedestrian sequences. The training offsets follow (range / 4).
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_ped.yaml
DATA_CONFIG:
  DATA_PATH: data/synthetic_kitti/training
  # The synthetic labeller annotates objects no ray reaches (KITTI's annotators label what they
  # see), so as on nuScenes a test tracklet needs a LiDAR point in its first box.
  EVAL_MIN_FIRST_BOX_POINTS: 1
  POINT_CLOUD_RANGE: [-1.6, -1.6, -3.0, 1.6, 1.6, 1.0]
  SEARCH_OFFSET: [0.8, 0.8]
  RESAMPLE_POINTS_THRESHOLD: 10   # a pedestrian covers ~1 pillar per 2 points at 0.1 m; 20 rejects most pairs
  DATA_PROCESSOR:
    VOXEL_SIZE: [0.1, 0.1, 4.0]
    MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  BATCH_SIZE_PER_GPU: 8
  NUM_EPOCHS: 20
  LR: 0.0005
  DECAY_STEP_LIST: [16, 19]
