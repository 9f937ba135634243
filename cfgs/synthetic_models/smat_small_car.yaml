# SMAT Car, small (PFE, depths [3, 4, 6, 3]): the baseline next to pillartrack_small_car.yaml.
_BASE_CONFIG_: cfgs/kitti_models/smat_car.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/synthetic_kitti_car.yaml
MODEL:
  _BASE_CONFIG_: small_model_base.yaml
OPTIMIZATION:
  _BASE_CONFIG_: small_optimization_base.yaml
TEST:
  _BASE_CONFIG_: small_test_base.yaml
