# PillarTrack Car, small: 0.2 m pillars (32 x 32 map, 8 x 8 head tokens) on the synthetic KITTI-layout data.
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_car.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/synthetic_kitti_car.yaml
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  _BASE_CONFIG_: small_optimization_base.yaml
TEST:
  _BASE_CONFIG_: small_test_base.yaml
