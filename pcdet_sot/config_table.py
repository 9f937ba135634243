"""Writes :mod:`pcdet_sot.builtin_config_keys`, the table of the built-in modules' config keys that
:mod:`pcdet_sot.config_schema` reads so that a config loads without importing torch:
``python -m pcdet_sot.config_table`` after a ``CONFIG_KEYS`` / ``TEST_KEYS`` / ``OPTIMIZATION_KEYS``
change (tests/test_config.py fails while the file differs). It imports the modules (so torch);
the check never imports this file.
"""
import pprint
from pathlib import Path

from .config_schema import declared_config_keys
from .config_specs import as_source
from .datasets.sot_dataset import SOTDatasetTemplate
from .registry import FAMILY_PACKAGES, get_family
from .tracking.builder import TEST_KEYS
from .train_utils.optimization import OPTIMIZATION_KEYS

TABLE_FILE = Path(__file__).with_name('builtin_config_keys.py')


def source(spec, indent=0):
    return pprint.pformat(as_source(spec), width=110 - indent, sort_dicts=False).replace('\n', '\n' + ' ' * indent)


def render_builtin_table():
    """The text of :data:`TABLE_FILE`, from the declarations."""
    families = {family: {name: declared_config_keys(cls) for name, cls in get_family(family).items()}
                for family in FAMILY_PACKAGES}
    parts = [f'{name} = {source(value, len(name) + 3)}\n' for name, value in (
        ('FAMILIES', families), ('DATASET_KEYS', SOTDatasetTemplate.CONFIG_KEYS), ('TEST_KEYS', TEST_KEYS),
        ('OPTIMIZATION_KEYS', OPTIMIZATION_KEYS))]
    return ('"""The config keys of the built-in modules and sections, read by pcdet_sot.config_schema so that a\n'
            'config loads without importing torch. Written by `python -m pcdet_sot.config_table` from the\n'
            'CONFIG_KEYS of the registered classes (FAMILIES), SOTDatasetTemplate.CONFIG_KEYS (DATASET_KEYS),\n'
            'tracking/builder.py (TEST_KEYS) and train_utils/optimization.py (OPTIMIZATION_KEYS): edit those,\n'
            'then run it again (tests/test_config.py fails while this file differs)."""\n'
            'from .config_specs import ANY, MapOf, Module, OneOf  # noqa: F401\n\n' + '\n'.join(parts))


if __name__ == '__main__':
    from pcdet_sot.config_table import TABLE_FILE as _FILE, render_builtin_table as _render  # not __main__'s copy

    _FILE.write_text(_render())
    print(f'wrote {_FILE}')
