# SMAT Car, small (PFE, depths [3, 4, 6, 3]): the baseline next to pillartrack_small_car.yaml.
_BASE_CONFIG_: cfgs/kitti_models/smat_car.yaml
DATA_CONFIG:
  DATA_PATH: data/synthetic_kitti/training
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
