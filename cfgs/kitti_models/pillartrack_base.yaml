# PillarTrack as in the paper: SMAT with PE-PFE, backbone depths [3, 1, 1, 1] and MLP ratios [8, 8, 4, 8].
_BASE_CONFIG_: smat_base.yaml

MODEL:
  NAME: PillarTrack
  VFE:
    NAME: PyramidPillarVFE
    BITS: 3                       # scales [8, 4, 2] + residual: 10 x 4 = 40 channels into the PFN
  BACKBONE_2D:
    DEPTHS: [3, 1, 1, 1]
    MLP_RATIOS: [8, 8, 4, 8]
