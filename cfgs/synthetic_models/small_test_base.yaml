# TEST-section settings of the small synthetic models (included as
# TEST: {_BASE_CONFIG_: small_test_base.yaml}).
# In the LiDAR frame of the synthetic ego (4-13 m/s) objects move ~0.6 m per scan, mostly the
# ego's own motion: search at the constant-velocity guess (docs/benchmarks.md has both models).
MOTION_MODEL: constant_velocity
