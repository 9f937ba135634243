_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking_cyc.yaml
MODEL:
  HEAD:
    NUM_PROPOSALS: 48
    MATCHER:
      ANGLE_COST: 1.0
