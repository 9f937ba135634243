# KITTI tracking Van on the KITTI replay (see kitti_replay_car.yaml), with the Car recipe and grid:
# +-3.2 m at 0.2 m pillars (a 32 x 32 map), not KITTI's +-6.4 m Van area, since the Van run starts
# from the Car run's weights; the search frame at the previous box's z. Chosen on the validation
# split, docs/benchmarks.md "KITTI replay: training levers" (tools/bench/bench_levers.py).
_BASE_CONFIG_: kitti_tracking_van.yaml
DATA_PATH: data/kitti_replay/training
DATA_PROCESSOR:
  VOXEL_SIZE: [0.2, 0.2, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 1024, test: 1024}
SEARCH_FRAME_Z: previous_box
POINT_CLOUD_RANGE: [-3.2, -3.2, -2.0, 3.2, 3.2, 2.0]
SEARCH_OFFSET: [1.6, 1.6, 0.4]
