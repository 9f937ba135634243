"""PillarVFE / PyramidPillarVFE (PE-PFE): hand-computed point features, masking, config keys."""
import numpy as np
import pytest
import torch
from easydict import EasyDict

from pcdet_sot.models.vfe import PillarVFE, PyramidPillarVFE
from pcdet_sot.models.vfe.pyramid_pillar_vfe import pyramid_encode

RANGE = [-16.0, -16.0, -3.0, 16.0, 16.0, 1.0]
VOXEL = [1.0, 1.0, 4.0]
# one pillar at (ix 29, iy 5): centre (13.5, -10.5, -1.0); two real points and a padded slot
# holding garbage that must be ignored
P1 = [13.3, -10.2, -0.5, 5.2]
P2 = [13.9, -10.8, -1.7, 3.1]
GARBAGE = [99.0, -99.0, 99.0, 99.0]
# hand-computed 10 channels: xyzr, offset to the points' mean (13.6, -10.5, -1.1), offset to the centre
RAW_P1 = [13.3, -10.2, -0.5, 5.2, -0.3, 0.3, 0.6, -0.2, 0.3, 0.5]
RAW_P2 = [13.9, -10.8, -1.7, 3.1, 0.3, -0.3, -0.6, 0.4, -0.3, -0.7]
# hand-computed pyramid codes [q8, q4, q2, r] of each channel (e.g. 13.3: round(13.3/8)=2, r=-2.7;
# round(-2.7/4)=-1, r=1.3; round(1.3/2)=1, r=-0.7)
PE_P1 = [[2, -1, 1, -0.7], [-1, -1, 1, -0.2], [0, 0, 0, -0.5], [1, -1, 1, -0.8],
         [0, 0, 0, -0.3], [0, 0, 0, 0.3], [0, 0, 0, 0.6], [0, 0, 0, -0.2], [0, 0, 0, 0.3], [0, 0, 0, 0.5]]
PE_P2 = [[2, -1, 1, -0.1], [-1, -1, 1, -0.8], [0, 0, -1, 0.3], [0, 1, 0, -0.9],
         [0, 0, 0, 0.3], [0, 0, 0, -0.3], [0, 0, 0, -0.6], [0, 0, 0, 0.4], [0, 0, 0, -0.3], [0, 0, 0, -0.7]]


def one_pillar_batch(padding=GARBAGE):
    return {
        'voxels': torch.tensor([[P1, P2, padding]], dtype=torch.float32),
        'voxel_num_points': torch.tensor([2], dtype=torch.int32),
        'voxel_coords': torch.tensor([[0, 0, 5, 29]], dtype=torch.int32),
        'batch_size': 1,
    }


def make_vfe(cls, **cfg):
    model_cfg = EasyDict(dict(NAME=cls.__name__, NUM_FILTERS=[64], USE_NORM=True), **cfg)
    # keyword wiring exactly as OpenPCDet's build_vfe passes it (extra kwargs accepted)
    return cls(model_cfg=model_cfg, num_point_features=4, point_cloud_range=np.array(RANGE),
               voxel_size=VOXEL, grid_size=np.array([32, 32, 1]), depth_downsample_factor=None)


def test_pfe_point_features_hand_computed():
    vfe = make_vfe(PillarVFE)
    features, mask = vfe.point_features(one_pillar_batch())
    assert features.shape == (1, 3, 10)
    assert mask.tolist() == [[True, True, False]]
    np.testing.assert_allclose(features[0, 0].numpy(), RAW_P1, atol=1e-5)
    np.testing.assert_allclose(features[0, 1].numpy(), RAW_P2, atol=1e-5)
    assert torch.all(features[0, 2] == 0)


def test_pe_pfe_output_equals_hand_computed_encoding():
    vfe = make_vfe(PyramidPillarVFE, BITS=3)
    features, _ = vfe.point_features(one_pillar_batch())
    assert features.shape == (1, 3, 40)
    assert vfe.pfn_layers[0].linear.in_features == 40
    np.testing.assert_allclose(features[0, 0].numpy(), np.ravel(PE_P1), atol=1e-5)
    np.testing.assert_allclose(features[0, 1].numpy(), np.ravel(PE_P2), atol=1e-5)
    assert torch.all(features[0, 2] == 0), 'padded slot must be zero after the encoding'


def test_pyramid_encode_bits_and_reconstruction():
    f = torch.tensor([13.3, -10.2, 0.7, -37.9])
    codes = pyramid_encode(f, 3).view(4, 4)
    np.testing.assert_allclose(codes[0].numpy(), [2, -1, 1, -0.7], atol=1e-5)
    recon = (codes[:, :3] * torch.tensor([8.0, 4.0, 2.0])).sum(1) + codes[:, 3]
    np.testing.assert_allclose(recon.numpy(), f.numpy(), atol=1e-5)
    codes2 = pyramid_encode(f, 2).view(4, 3)  # scales [4, 2] + residual
    np.testing.assert_allclose(codes2[0].numpy(), [3, 1, -0.7], atol=1e-5)
    with pytest.raises(ValueError, match='BITS'):
        pyramid_encode(f, 0)


@pytest.mark.parametrize('cls', [PillarVFE, PyramidPillarVFE])
def test_padded_slots_do_not_change_output(cls):
    vfe = make_vfe(cls).eval()
    with torch.no_grad():
        clean = vfe(one_pillar_batch(padding=[0.0, 0.0, 0.0, 0.0]))['pillar_features']
        dirty = vfe(one_pillar_batch())['pillar_features']
    assert clean.shape == (1, 64)
    torch.testing.assert_close(clean, dirty)
    assert vfe.get_output_feature_dim() == 64


def test_pfe_options_and_alias():
    assert make_vfe(PillarVFE, WITH_DISTANCE=True).pfn_layers[0].linear.in_features == 11
    assert make_vfe(PillarVFE, USE_ABSLOTE_XYZ=False).pfn_layers[0].linear.in_features == 7
    assert make_vfe(PillarVFE, USE_ABSOLUTE_XYZ=False).pfn_layers[0].linear.in_features == 7
    assert make_vfe(PyramidPillarVFE, USE_ABSOLUTE_XYZ=False).pfn_layers[0].linear.in_features == 28
    with pytest.raises(ValueError, match='USE_ABSLOTE_XYZ and USE_ABSOLUTE_XYZ'):
        make_vfe(PillarVFE, USE_ABSLOTE_XYZ=True, USE_ABSOLUTE_XYZ=False)
    vfe = make_vfe(PillarVFE, USE_ABSOLUTE_XYZ=False)
    features, _ = vfe.point_features(one_pillar_batch())
    np.testing.assert_allclose(features[0, 0].numpy(), RAW_P1[3:], atol=1e-5)
    assert isinstance(make_vfe(PillarVFE, USE_NORM=False).pfn_layers[0].linear.bias, torch.nn.Parameter)


def test_two_pfn_layers_and_activation():
    vfe = make_vfe(PillarVFE, NUM_FILTERS=[32, 64])
    assert [layer.linear.out_features for layer in vfe.pfn_layers] == [16, 64]
    assert isinstance(vfe.pfn_layers[0].act, torch.nn.LeakyReLU) and vfe.pfn_layers[0].act.negative_slope == 0.01
    bn = vfe.pfn_layers[0].norm
    assert bn.eps == 1e-3 and bn.momentum == 0.01
    out = vfe(one_pillar_batch())['pillar_features']
    assert out.shape == (1, 64) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match='NUM_FILTERS'):
        make_vfe(PillarVFE, NUM_FILTERS=[])


def test_wrong_point_width_is_reported():
    vfe = make_vfe(PillarVFE)
    batch = one_pillar_batch()
    batch['voxels'] = batch['voxels'][..., :3]
    with pytest.raises(ValueError, match=r'voxels must be \(M, P, 4\)'):
        vfe(batch)


@pytest.mark.parametrize('bits', [1, 2, 3, 4])
def test_pyramid_encode_written_in_place_is_the_stacked_definition_bit_for_bit(bits):
    from pcdet_sot.models.vfe.pyramid_pillar_vfe import _pyramid_levels

    g = torch.Generator().manual_seed(bits)
    f = torch.randn(40, 32, 10, generator=g) * 20
    f[0] = torch.randint(-40, 40, (32, 10), generator=g).float() + 0.5   # halves round to even
    f[1, :, 0] = 2.0 ** bits * torch.arange(-16, 16).float()              # exact multiples of the top scale
    assert torch.equal(pyramid_encode(f, bits), _pyramid_levels(f, bits))
    leaf = f.clone().requires_grad_(True)                                  # autograd takes the stacked form
    pyramid_encode(leaf, bits).sum().backward()
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()
