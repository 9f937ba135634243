_BASE_CONFIG_: pillartrack_base.yaml
DATA_CONFIG:
  CATEGORY: car                  # the dataset config's range: 85 x 85 pillars (see there)
