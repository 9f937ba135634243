_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/kitti_tracking_car.yaml
# The head's defaults (64 proposals, angle cost 2, code weights [1, 1, 1.5, 1, 1]) are Car's.
