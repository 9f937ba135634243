"""Module registries, OpenPCDet style.

Each module family has one ``__all__`` dict in its package (``pcdet_sot.models.vfe.__all__``
and so on) mapping a config ``NAME`` to a class. This module is the single place that knows
where those dicts live, lets outside code add to them (``register``), discovers plugins
through the ``pcdet_sot.plugins`` entry-point group, and resolves a ``NAME`` with an error
that lists the valid names.
"""
import functools
import importlib
from importlib import metadata

FAMILY_PACKAGES = {
    'VFE': 'pcdet_sot.models.vfe',
    'MAP_TO_BEV': 'pcdet_sot.models.map_to_bev',
    'BACKBONE_2D': 'pcdet_sot.models.backbones_2d',
    'NECK': 'pcdet_sot.models.necks',
    'HEAD': 'pcdet_sot.models.heads',
    'TRACKER': 'pcdet_sot.models.trackers',
    'DATASET': 'pcdet_sot.datasets',
}
ENTRY_POINT_GROUP = 'pcdet_sot.plugins'

_plugins_loaded = False
_config_keys = {}  # class -> CONFIG_KEYS given to register() (for classes one cannot edit)


class RegistryError(KeyError):
    """Unknown family or unknown NAME; the message lists the valid choices."""

    def __str__(self):
        return str(self.args[0])


def _check_family(family):
    if family not in FAMILY_PACKAGES:
        raise RegistryError(f"unknown module family '{family}'; valid families: "
                            f"{', '.join(FAMILY_PACKAGES)}")


def get_family(family):
    """The ``__all__`` dict of a family (the live dict, not a copy)."""
    _check_family(family)
    return importlib.import_module(FAMILY_PACKAGES[family]).__all__


def register(family, name=None, obj=None, override=False, config_keys=None):
    """Add ``obj`` to a family under ``name`` (default: its ``__name__``).

    Usable as a decorator (``@register('HEAD')``) or as a call
    (``register('HEAD', 'MyHead', MyHead)``). Registering a name that already exists raises
    unless ``override=True``. ``config_keys``: the keys its config section may hold (see
    :mod:`pcdet_sot.config_schema`), for a class without a ``CONFIG_KEYS`` attribute.
    """
    _check_family(family)

    def _add(target):
        key = name or target.__name__
        table = get_family(family)
        if key in table and table[key] is not target and not override:
            raise RegistryError(f"{family} already has a module named '{key}' "
                                f"({table[key].__module__}.{table[key].__qualname__}); "
                                f"pass override=True to replace it")
        table[key] = target
        if config_keys is not None:
            _config_keys[target] = dict(config_keys)
        return target

    return _add(obj) if obj is not None else _add


def registered_config_keys(cls):
    """The ``config_keys`` given to :func:`register` for ``cls``, or None."""
    return _config_keys.get(cls)


def load_plugins(force=False):
    """Import every entry point of the ``pcdet_sot.plugins`` group once.

    An entry point names a module (importing it runs its ``register`` calls) or a callable,
    which is called with no arguments. Returns the names of the entry points loaded.
    """
    global _plugins_loaded
    if _plugins_loaded and not force:
        return []
    _plugins_loaded = True
    loaded = []
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        target = ep.load()
        if callable(target) and not isinstance(target, type):
            target()
        loaded.append(ep.name)
    return loaded


@functools.lru_cache(maxsize=None)
def plugins_installed():
    """Whether any distribution declares an entry point of the ``pcdet_sot.plugins`` group
    (read from the installed metadata, nothing imported; once per process, as :func:`load_plugins`
    reads them: a plugin loaded later has imported its family's package anyway)."""
    return bool(metadata.entry_points(group=ENTRY_POINT_GROUP))


def get_module(family, name):
    """Resolve ``name`` in ``family``; plugins are discovered before giving up."""
    table = get_family(family)
    if name not in table:
        load_plugins()
        table = get_family(family)
    if name not in table:
        valid = ', '.join(sorted(table)) or '(none registered)'
        raise RegistryError(f"unknown {family} NAME '{name}'; registered {family} modules: {valid}")
    return table[name]


def list_modules():
    """``{family: sorted names}`` for every family, plugins included."""
    load_plugins()
    return {family: sorted(get_family(family)) for family in FAMILY_PACKAGES}
