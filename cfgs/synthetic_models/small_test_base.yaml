# TEST-section settings of the small synthetic models (included as
# TEST: {_BASE_CONFIG_: small_test_base.yaml}).
# In the LiDAR frame of the synthetic ego (4-13 m/s) objects move ~0.6 m per scan, mostly the
# ego's own motion: search at the constant-velocity guess (docs/benchmarks.md has both models).
MOTION_MODEL: constant_velocity
FAST_PATH:
  # ONNX Runtime for one tracker's frame (its per-operation cost on these small maps is lower),
  # TorchScript for track_batch's larger batches (docs/benchmarks.md, the small-model sections);
  # needs the onnx extra (pip install -e ".[onnx]")
  DENSE_ENGINE: mixed
