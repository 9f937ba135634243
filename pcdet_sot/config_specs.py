"""The spec types of declared config keys and :class:`ConfigError` (the table in
:mod:`pcdet_sot.config_schema`'s docstring): plain classes with no imports, so that the key table
(:mod:`pcdet_sot.builtin_config_keys`), the check and the declaring modules all name them
without importing one another."""


class ConfigError(ValueError):
    """A config that cannot be used: a file, key or value named in the message."""


class _Any:
    def __repr__(self):
        return 'ANY'


ANY = _Any()


class MapOf:
    """A mapping with free keys (split names, modes) whose values all match ``value``."""

    def __init__(self, value):
        self.value = value

    def __repr__(self):
        return f'MapOf({as_source(self.value)!r})'


class OneOf:
    """One of ``choices`` (the names a value selects from, checked when the config loads rather
    than when the code first uses it)."""

    def __init__(self, *choices):
        self.choices = tuple(choices)

    def __repr__(self):
        return f"OneOf({', '.join(map(repr, self.choices))})"


class Module:
    """A section whose ``name_key`` names a class of registry ``family``; ``extra()`` gives keys
    that every class of the family accepts (the dataset processor's keys for DATA_CONFIG).
    ``table``: ``{NAME: keys}`` instead of a registry family (the augmentations)."""

    def __init__(self, family, name_key='NAME', extra=None, table=None):
        self.family, self.name_key, self.extra, self.table = family, name_key, extra, table

    def __repr__(self):
        name_key = '' if self.name_key == 'NAME' else f', name_key={self.name_key!r}'
        extra = '' if self.extra is None else f', extra={self.extra!r}'
        table = '' if self.table is None else f', table={as_source(self.table)!r}'
        return f'Module({self.family!r}{name_key}{extra}{table})'


class _Source:
    def __init__(self, text):
        self.text = text

    def __repr__(self):
        return self.text


def as_source(spec):
    """``spec`` with its types and spec objects as objects whose repr is their Python source."""
    if isinstance(spec, type) or spec is None:
        return _Source(getattr(spec, '__name__', 'None'))
    if isinstance(spec, (list, tuple)):
        return type(spec)(map(as_source, spec))
    if isinstance(spec, dict):
        return {key: as_source(value) for key, value in spec.items()}
    return _Source(repr(spec))
