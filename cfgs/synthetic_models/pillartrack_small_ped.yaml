# PillarTrack Pedestrian, small, on the synthetic KITTI-layout data (data: dataset_configs/synthetic_kitti_ped.yaml).
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_ped.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/synthetic_kitti_ped.yaml
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  BATCH_SIZE_PER_GPU: 8
  NUM_EPOCHS: 20
  LR: 0.0005
  DECAY_STEP_LIST: [16, 19]
TEST:
  # In the LiDAR frame of the synthetic ego (4-13 m/s) objects move ~0.6 m per scan, mostly the
  # ego's own motion: search at the constant-velocity guess (docs/benchmarks.md has both models).
  MOTION_MODEL: constant_velocity
