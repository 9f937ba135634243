# SMAT Car, small (cfgs/synthetic_models/small_model_base.yaml), on the KITTI replay
# (tools/make_replay.py). TEST is the KITTI model's: the paper's protocol (MOTION_MODEL none).
_BASE_CONFIG_: cfgs/kitti_models/smat_car.yaml
DATA_CONFIG:
  _BASE_CONFIG_: cfgs/dataset_configs/kitti_replay_car.yaml
MODEL:
  _BASE_CONFIG_: cfgs/synthetic_models/small_model_base.yaml
  HEAD:
    LOSS_CONFIG:   # z weighs 9, not 1.5: at 1.5 the network ignores the points' heights (bench_levers)
      CODE_WEIGHTS: [1.0, 1.0, 9.0, 1.0, 1.0]
OPTIMIZATION:
  _BASE_CONFIG_: cfgs/synthetic_models/small_optimization_base.yaml
TEST:
  FAST_PATH:   # the small network: cfgs/synthetic_models/small_test_base.yaml says why
    DENSE_ENGINE: mixed
