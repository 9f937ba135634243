# PillarTrack Pedestrian, small: 0.075 m pillars (32 x 32 map) on the synthetic KITTI-layout data.
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_ped.yaml
DATA_CONFIG:
  DATA_PATH: data/synthetic_kitti/training
  DATA_PROCESSOR:
    VOXEL_SIZE: [0.075, 0.075, 4.0]
    MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  BATCH_SIZE_PER_GPU: 8
  NUM_EPOCHS: 20
  LR: 0.0005
  DECAY_STEP_LIST: [16, 19]
