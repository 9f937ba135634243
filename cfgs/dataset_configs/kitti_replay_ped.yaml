# KITTI tracking Pedestrian on the KITTI replay (see kitti_replay_car.yaml): KITTI's +-1.2 m
# search area at 0.075 m pillars, a 32 x 32 map.
_BASE_CONFIG_: kitti_tracking_ped.yaml
DATA_PATH: data/kitti_replay/training
RESAMPLE_POINTS_THRESHOLD: 10   # a far pedestrian holds ~10-20 points; 20 rejects most of them
DATA_PROCESSOR:
  VOXEL_SIZE: [0.075, 0.075, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
# The Car recipe (kitti_replay_car.yaml): the search frame at the previous box's z, +-0.4 m of z
# jitter; chosen on the validation split, docs/benchmarks.md "KITTI replay: training levers"
# (tools/bench/bench_levers.py).
SEARCH_FRAME_Z: previous_box
POINT_CLOUD_RANGE: [-1.2, -1.2, -2.0, 1.2, 1.2, 2.0]
SEARCH_OFFSET: [0.6, 0.6, 0.4]
