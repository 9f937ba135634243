# PillarTrack Pedestrian, small, on the synthetic KITTI-layout data (data: dataset_configs/synthetic_kitti_ped.yaml).
_BASE_CONFIG_: cfgs/kitti_models/pillartrack_ped.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/synthetic_kitti_ped.yaml
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  _BASE_CONFIG_: small_optimization_base.yaml
TEST:
  _BASE_CONFIG_: small_test_base.yaml
