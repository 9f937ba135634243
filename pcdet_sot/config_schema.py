"""The declared keys of a config: a key that no module reads is an error, not silently ignored.

Every module declares the config keys it reads in a ``CONFIG_KEYS`` class attribute (a subclass
adds to those of its bases); the sections without a ``NAME`` are declared next to the code that
reads them (``OPTIMIZATION_KEYS``, ``TEST_KEYS``, ``SOTDatasetTemplate.CONFIG_KEYS``). A spec is
plain Python, so a plugin needs no import to declare its keys:

=================== ===========================================================
spec                accepts
=================== ===========================================================
``int``             an int (not a bool, not 16.7)
``float``           a float or an int
``bool``, ``str``   a bool (true / false), a string
``None``            null
``[spec]``          a list whose items match ``spec``; ``list``: any list
``{KEY: spec}``     a section with (some of) these keys; ``dict``: any mapping
``(spec, spec)``    one of them (``(int, None)``: an int or null)
``MapOf(spec)``     a mapping with free keys whose values match ``spec``
``OneOf(a, b, ...)`` one of these values (a name the code looks up: ``TEST.MOTION_MODEL``)
``Module(family)``  a section whose ``NAME`` picks a registered class; its keys are that
                    class's ``CONFIG_KEYS``
``ANY``             anything
=================== ===========================================================

:func:`check_config` runs after ``_BASE_CONFIG_`` layering in ``cfg_from_yaml_file`` and after
``--set`` in ``cfg_from_list``. Errors name the file that wrote the key, the key, and the closest
valid key (or the expected type). A key that the selected module does not read but another
module of its family does (``BITS`` of PyramidPillarVFE left in a section whose NAME became
PillarVFE) is kept and logged as ignored. A module that declares no ``CONFIG_KEYS`` (an outside
plugin) has its section left unchecked, with a warning.

The check imports neither torch nor the modules: the keys of the built-in modules and of the
sections without a ``NAME`` are read from :mod:`pcdet_sot.builtin_config_keys`, a table written
from the declarations by ``python -m pcdet_sot.config_table`` (tests/test_config.py holds it
equal to them). A family's registry itself (its ``__all__``, plugins included) is read instead
once its package is imported (where ``register`` adds classes) or when entry-point plugins are
installed.
"""
import difflib
import logging
import sys

from .config_specs import ANY, ConfigError, MapOf, Module, OneOf  # noqa: F401  (the spec types, imported from here too)

# removed keys and what replaced them (issue 31): the load error says so instead of listing the valid keys
REPLACED_KEYS = {'TEST.FAST_PATH.BF16': 'replaced by TEST.FAST_PATH.PRECISION bf16',
                 'TEST.FAST_PATH.INT8': 'replaced by TEST.FAST_PATH.PRECISION int8',
                 'TEST.FAST_PATH.ONEDNN_FUSION': 'folded into TEST.FAST_PATH.DENSE_ENGINE: torchscript fuses from '
                                                 '2 maps / 4 pairs, onnxruntime and eager do not'}

LOGGER = logging.getLogger(__name__)
CODE_SET_KEYS = ('ROOT_DIR', 'LOCAL_RANK', 'TAG', 'EXP_GROUP_PATH')  # written by the code, not by files


def module_choices(spec):
    """``{NAME: keys or None}`` of every choice of a :class:`Module` spec."""
    if spec.table is not None:
        return dict(spec.table)
    if not _registry_in_use(spec.family):
        return dict(_builtin_table().FAMILIES[spec.family])
    from .registry import list_modules, get_family

    list_modules()  # plugins included
    return {name: declared_config_keys(cls) for name, cls in get_family(spec.family).items()}


def _registry_in_use(family):
    """Whether ``family``'s classes may differ from the built-in ones: its package is imported
    (``register`` imports it) or entry-point plugins are installed."""
    from .registry import FAMILY_PACKAGES, plugins_installed

    return FAMILY_PACKAGES[family] in sys.modules or plugins_installed()


def _builtin_table():
    from . import builtin_config_keys

    return builtin_config_keys


def declared_config_keys(cls):
    """The keys ``cls`` reads (``CONFIG_KEYS`` over its bases, or given to ``register``), or None."""
    from .registry import registered_config_keys

    given = registered_config_keys(cls)
    if given is not None:
        return dict(given)
    layers = [vars(c)['CONFIG_KEYS'] for c in reversed(cls.__mro__) if 'CONFIG_KEYS' in vars(c)]
    if not layers:
        return None
    return {k: v for layer in layers for k, v in layer.items()}


def _describe(spec):
    names = {int: 'an int', float: 'a float', bool: 'a bool (true / false)', str: 'a string',
             list: 'a list', dict: 'a mapping', None: 'null'}
    if isinstance(spec, tuple):
        return ' or '.join(_describe(s) for s in spec)
    if isinstance(spec, list):
        return f'a list of {_describe(spec[0])} values'
    if isinstance(spec, (dict, MapOf, Module)):
        return 'a section (mapping)'
    if isinstance(spec, OneOf):
        return 'one of ' + ', '.join(map(repr, spec.choices))
    return names.get(spec, 'anything')


def _matches_scalar(value, spec):
    if spec is None:
        return value is None
    if isinstance(spec, OneOf):
        return isinstance(value, str) and value in spec.choices
    if spec is bool or spec is str or spec is list or spec is dict:
        return isinstance(value, spec)
    if spec is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if spec is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    raise TypeError(f'not a config key spec: {spec!r}')


def _shape(spec):
    if isinstance(spec, (dict, MapOf, Module)) or spec is dict:
        return dict
    if isinstance(spec, list) or spec is list:
        return list
    return None


class _Check:
    def __init__(self, origins, default_origin):
        self.origins, self.default_origin = origins or {}, default_origin
        self.errors, self.warnings = [], []

    def where(self, path):
        for depth in range(len(path), 0, -1):
            if path[:depth] in self.origins:
                return str(self.origins[path[:depth]])
        return self.default_origin

    def error(self, path, text):
        self.errors.append(f"{self.where(path)}: {'.'.join(map(str, path)) or '<root>'}: {text}")

    def value(self, value, spec, path):
        if spec is ANY:
            return
        if isinstance(spec, tuple):
            same = [s for s in spec if _shape(s) is not None and isinstance(value, _shape(s))]
            if len(same) == 1:
                return self.value(value, same[0], path)
            if any(_shape(s) is None and s is not ANY and _matches_scalar(value, s) for s in spec) or ANY in spec:
                return
            return self.type_error(value, spec, path)
        if isinstance(spec, list):
            if not isinstance(value, list):
                return self.type_error(value, spec, path)
            for i, item in enumerate(value):
                self.value(item, spec[0], path + (i,))
            return
        if isinstance(spec, (dict, MapOf, Module)):
            if not isinstance(value, dict):
                return self.type_error(value, spec, path)
            if isinstance(spec, MapOf):
                for key, item in value.items():
                    self.value(item, spec.value, path + (key,))
            elif isinstance(spec, Module):
                self.module(value, spec, path)
            else:
                self.section(value, spec, path)
            return
        if not _matches_scalar(value, spec):
            self.type_error(value, spec, path)

    def type_error(self, value, spec, path):
        hint = ''
        if isinstance(spec, OneOf) and isinstance(value, str):
            close = difflib.get_close_matches(value, spec.choices, n=1)
            hint = f' (did you mean {close[0]!r}?)' if close else ''
        elif isinstance(value, str) and spec in (float, int):
            try:
                float(value)
                hint = ' (YAML reads a number without a dot, like 1e-4, as a string: write 1.0e-4)'
            except ValueError:
                pass
        self.error(path, f'expected {_describe(spec)}, got {value!r} ({type(value).__name__}){hint}')

    def section(self, value, keys, path, owner='', siblings=None):
        for key, item in value.items():
            if key in keys:
                self.value(item, keys[key], path + (key,))
            elif siblings and key in siblings:
                self.warnings.append(f"{self.where(path + (key,))}: {'.'.join(map(str, path + (key,)))} is read by "
                                     f"{', '.join(siblings[key])}, not by {owner}: ignored")
            else:
                close = difflib.get_close_matches(str(key), [str(k) for k in keys], n=1)
                hint = f'did you mean {close[0]}?' if close else f"valid keys: {', '.join(sorted(map(str, keys)))}"
                hint = REPLACED_KEYS.get('.'.join(map(str, path + (key,))), hint)
                self.error(path + (key,), f"unknown key{' of ' + owner if owner else ''} (no module reads it); {hint}")

    def module(self, value, spec, path):
        name = value.get(spec.name_key)
        choices = module_choices(spec)
        if name not in choices:
            got = f'unknown {spec.family} {name!r}' if isinstance(name, str) else f'needs a {spec.name_key}'
            return self.error(path + (spec.name_key,), f"{got}; registered {spec.family} names: "
                                                       f"{', '.join(sorted(choices))}")
        keys = choices[name]
        if keys is None:
            self.warnings.append(f"{self.where(path)}: {'.'.join(map(str, path))}: {spec.family} {name} declares no "
                                 f"CONFIG_KEYS, its keys are not checked (docs/plugins.md)")
            return
        keys = {spec.name_key: str, **(spec.extra() if spec.extra else {}), **keys}
        siblings = {}
        for other_name, other_keys in choices.items():
            for key in (other_keys or {}) if other_name != name else ():
                siblings.setdefault(key, []).append(other_name)
        self.section(value, keys, path, owner=f'{spec.family} {name}', siblings=siblings)


def config_keys():
    """The keys of a full model config (DATA_CONFIG, MODEL, OPTIMIZATION, TEST)."""
    table = _builtin_table()
    data = Module('DATASET', name_key='DATASET', extra=lambda: table.DATASET_KEYS)
    return {'DATA_CONFIG': data, 'MODEL': Module('TRACKER'), 'OPTIMIZATION': table.OPTIMIZATION_KEYS,
            'TEST': table.TEST_KEYS, **{key: ANY for key in CODE_SET_KEYS}}


def check_config(config, origins=None, default_origin='the config'):
    """Raise :class:`ConfigError` listing every undeclared or mistyped key of ``config`` (a full
    model config, or a dataset config: one with a top-level ``DATASET``); log the ignored ones.

    ``origins``: ``{key path tuple: file}`` naming where each key was written.
    """
    check = _Check(origins, default_origin)
    keys = config_keys()
    if 'DATASET' in config and 'MODEL' not in config:
        check.module(config, keys['DATA_CONFIG'], ())
    else:
        check.section(config, keys, ())
    for text in check.warnings:
        LOGGER.warning(text)
    if check.errors:
        raise ConfigError('config keys that no module reads, or of the wrong type:\n  ' + '\n  '.join(check.errors))
    return config

