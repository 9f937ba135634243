# The authors' released Car model: backbone dims [32, 64, 120, 256], MLP ratios [8, 8, 4, 4], and,
# like every released config but Cyclist's, the plain PFE (the paper uses PE-PFE throughout:
# --set MODEL.VFE.NAME PyramidPillarVFE).
_BASE_CONFIG_: pillartrack_car.yaml
MODEL:
  VFE:
    NAME: PillarVFE
  BACKBONE_2D:
    EMBED_DIMS: [32, 64, 120, 256]
    MLP_RATIOS: [8, 8, 4, 4]
