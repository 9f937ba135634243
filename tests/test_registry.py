import sys

import pytest
from easydict import EasyDict

from pcdet_sot import registry
from plugin_packages import write_distribution


@pytest.fixture
def clean_heads():
    table = registry.get_family('HEAD')
    before = dict(table)
    yield table
    table.clear()
    table.update(before)


def test_every_config_name_resolves_to_its_class():
    """Each family's table maps the NAME a config writes to the class of that name, and
    get_module looks it up there."""
    expected = {'VFE': 'PyramidPillarVFE', 'MAP_TO_BEV': 'PointPillarScatter', 'BACKBONE_2D': 'PVTv2Siamese',
                'NECK': 'CrossFPN', 'HEAD': 'SetPredictionHead', 'TRACKER': 'PillarTrack',
                'DATASET': 'KittiTrackingDataset'}
    assert set(expected) == set(registry.FAMILY_PACKAGES)
    for family, name in expected.items():
        table = registry.get_family(family)
        assert name in table and registry.get_module(family, name) is table[name]
        assert all(cls.__name__ == key for key, cls in table.items()), family


def test_unknown_name_lists_registered_names(clean_heads):
    registry.register('HEAD', 'KnownHead', type('KnownHead', (), {}))
    with pytest.raises(registry.RegistryError, match=r"unknown HEAD NAME 'Nope'.*KnownHead"):
        registry.get_module('HEAD', 'Nope')
    with pytest.raises(registry.RegistryError, match='valid families'):
        registry.get_module('HEADS', 'x')


def test_register_decorator_and_override(clean_heads):
    @registry.register('HEAD')
    class MyHead:
        pass

    assert registry.get_module('HEAD', 'MyHead') is MyHead
    other = type('MyHead', (), {})
    with pytest.raises(registry.RegistryError, match='already has'):
        registry.register('HEAD', obj=other)
    registry.register('HEAD', obj=other, override=True)
    assert registry.get_module('HEAD', 'MyHead') is other


def test_plugin_distribution_found_through_entry_point(tmp_path, monkeypatch, clean_heads):
    write_distribution(tmp_path, 'sot-plugin-demo', '0.1', {'pcdet_sot.plugins': {'demo': 'sot_plugin_demo'}},
                       {'sot_plugin_demo/__init__.py': """
        from pcdet_sot.registry import register

        @register('HEAD')
        class PluginHead:
            def __init__(self, model_cfg, **kwargs):
                self.model_cfg = model_cfg
                self.kwargs = kwargs
    """})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, '_plugins_loaded', False)
    monkeypatch.delitem(sys.modules, 'sot_plugin_demo', raising=False)

    head_cfg = EasyDict({'NAME': 'PluginHead', 'WIDTH': 8})
    cls = registry.get_module('HEAD', head_cfg.NAME)  # miss -> entry points loaded
    head = cls(model_cfg=head_cfg, input_channels=4)
    assert type(head).__module__ == 'sot_plugin_demo'
    assert head.model_cfg.WIDTH == 8 and head.kwargs == {'input_channels': 4}
    assert 'PluginHead' in registry.list_modules()['HEAD']
