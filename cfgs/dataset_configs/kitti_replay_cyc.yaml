# KITTI tracking Cyclist on the KITTI replay (see kitti_replay_car.yaml): KITTI's +-1.6 m search
# area at 0.1 m pillars, a 32 x 32 map.
_BASE_CONFIG_: kitti_tracking_cyc.yaml
DATA_PATH: data/kitti_replay/training
RESAMPLE_POINTS_THRESHOLD: 10   # as Pedestrian: a far cyclist holds few points
DATA_PROCESSOR:
  VOXEL_SIZE: [0.1, 0.1, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
# The Car recipe (kitti_replay_car.yaml): the search frame at the previous box's z, +-0.4 m of z
# jitter; chosen on the validation split, docs/benchmarks.md "KITTI replay: training levers"
# (tools/bench/bench_levers.py).
SEARCH_FRAME_Z: previous_box
POINT_CLOUD_RANGE: [-1.6, -1.6, -2.0, 1.6, 1.6, 2.0]
SEARCH_OFFSET: [0.8, 0.8, 0.4]
