# KITTI tracking Van on the KITTI replay (see kitti_replay_car.yaml): KITTI's +-6.4 m Van area at the
# Car's 0.2 m pillars (a 64 x 64 map), so the run starts from the Car run's weights and a van that
# drifted 5-6 m off the search centre is still inside it; the search frame at the previous box's z.
# Chosen on the validation split, docs/benchmarks.md "KITTI replay: training levers"
# (tools/bench/bench_levers.py).
_BASE_CONFIG_: kitti_tracking_van.yaml
DATA_PATH: data/kitti_replay/training
DATA_PROCESSOR:
  VOXEL_SIZE: [0.2, 0.2, 4.0]
  MAX_NUMBER_OF_VOXELS: {train: 4096, test: 4096}
SEARCH_FRAME_Z: previous_box
POINT_CLOUD_RANGE: [-6.4, -6.4, -2.0, 6.4, 6.4, 2.0]
SEARCH_OFFSET: [3.2, 3.2, 0.4]
