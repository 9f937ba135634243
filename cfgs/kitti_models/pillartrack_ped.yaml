_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking_ped.yaml
MODEL:
  HEAD:
    NUM_PROPOSALS: 32
    LOSS_CONFIG:
      CODE_WEIGHTS: [1.5, 1.5, 1.5, 1.0, 1.0]
