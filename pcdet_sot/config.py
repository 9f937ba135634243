"""YAML configs as EasyDicts, OpenPCDet style.

``_BASE_CONFIG_`` (at the top of a file or inside any section) names a YAML file that the
section starts from. Its path is resolved, in order: as an absolute path; relative to the
directory of the file that names it; relative to the package's ``cfgs/`` root; relative to
the repository root (so OpenPCDet's ``cfgs/dataset_configs/x.yaml`` spelling works). Nested
dicts merge key by key; lists and scalars replace.

After layering (and after ``--set``) every key is checked against the keys the modules declare
(:mod:`pcdet_sot.config_schema`): a key no module reads or a value of the wrong type is an error
naming the file that wrote it. A key given twice in one mapping of a YAML file is an error.
"""
import ast
from pathlib import Path

import yaml
from easydict import EasyDict

from .config_specs import ConfigError

ROOT_DIR = Path(__file__).resolve().parent.parent
CFG_ROOT = ROOT_DIR / 'cfgs'
BASE_KEY = '_BASE_CONFIG_'


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (the last would win)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise ConfigError(f"{key_node.start_mark.name}, line {line}: duplicate key '{key}' "
                                  f"(first given at line {seen[key]})")
            seen[key] = line
        return super().construct_mapping(node, deep)


def resolve_config_path(name, including_file=None):
    """Find the file a ``_BASE_CONFIG_`` entry (or a ``--cfg_file``) names."""
    path = Path(name).expanduser()
    candidates = [path] if path.is_absolute() else []
    if not path.is_absolute():
        if including_file is not None:
            candidates.append(Path(including_file).resolve().parent / path)
        else:
            candidates.append(Path.cwd() / path)
        candidates += [CFG_ROOT / path, ROOT_DIR / path]
    for cand in candidates:
        if cand.is_file():
            return cand.resolve()
    where = f" (named in {including_file})" if including_file else ''
    raise ConfigError(f"config file '{name}'{where} not found; tried: "
                      + ', '.join(str(c) for c in candidates))


def merge_new_config(config, new_config):
    """Merge ``new_config`` into ``config`` in place: dicts recurse, anything else replaces."""
    for key, val in new_config.items():
        if isinstance(val, dict) and isinstance(config.get(key), dict):
            merge_new_config(config[key], val)
        else:
            config[key] = val
    return config


def _expand_bases(node, source_file, stack, origins, prefix=()):
    """Replace every ``_BASE_CONFIG_`` in ``node`` (recursively) by the merged base file;
    ``origins[key path] = file`` records which file wrote each key."""
    if isinstance(node, list):
        return [_expand_bases(v, source_file, stack, {}, prefix) for v in node]
    if not isinstance(node, dict):
        return node
    result = {}
    if BASE_KEY in node:
        base_path = resolve_config_path(node[BASE_KEY], source_file)
        result, base_origins = _load_yaml_tree(base_path, stack)
        origins.update({prefix + k: f for k, f in base_origins.items()})
    for key, val in node.items():
        if key == BASE_KEY:
            continue
        origins[prefix + (key,)] = source_file
        val = _expand_bases(val, source_file, stack, origins, prefix + (key,))
        if isinstance(val, dict) and isinstance(result.get(key), dict):
            merge_new_config(result[key], val)
        else:
            result[key] = val
    return result


def _load_yaml_tree(path, stack=()):
    """``(tree, origins)`` of a config file, bases expanded."""
    path = Path(path).resolve()
    if path in stack:
        chain = ' -> '.join(str(p) for p in (*stack, path))
        raise ConfigError(f"circular _BASE_CONFIG_ chain: {chain}")
    try:
        with open(path) as f:
            data = yaml.load(f, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as err:
        raise ConfigError(f"cannot parse YAML file {path}: {err}") from err
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top, got {type(data).__name__}")
    origins = {}
    return _expand_bases(data, path, (*stack, path), origins), origins


def cfg_from_yaml_file(cfg_file, config=None, check=True):
    """Load ``cfg_file`` (bases expanded) and merge it into ``config`` (default: a new EasyDict).

    ``check``: refuse keys that no module reads and values of the wrong type
    (:func:`pcdet_sot.config_schema.check_config`); False only for YAML that is not a pcdet_sot
    config.
    """
    config = EasyDict() if config is None else config
    path = resolve_config_path(cfg_file)
    tree, origins = _load_yaml_tree(path)
    merge_new_config(config, EasyDict(tree))
    if check:
        from .config_schema import check_config
        check_config(config, origins, default_origin=str(path))
    return config


def _parse_value(text):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _coerce(key, old, new_text):
    """Type-check a ``--set`` value against the value it replaces."""
    new = _parse_value(new_text) if isinstance(new_text, str) else new_text
    if old is None:
        return new
    if isinstance(old, bool):
        if isinstance(new, bool):
            return new
        if isinstance(new, str) and new.lower() in ('true', 'false'):
            return new.lower() == 'true'
    elif isinstance(old, (int, float)):
        if isinstance(new, (int, float)) and not isinstance(new, bool):
            if isinstance(old, int) and isinstance(new, float) and not new.is_integer():
                raise ConfigError(f"--set {key}: expected an int like {old!r}, got {new_text!r}")
            return type(old)(new)
    elif isinstance(old, str):
        return new_text if isinstance(new_text, str) else str(new)
    elif isinstance(old, (list, tuple)):
        if isinstance(new, (list, tuple)):
            return list(new)
        if isinstance(new_text, str) and ',' in new_text:
            return [_parse_value(v) for v in new_text.split(',')]
    elif isinstance(old, dict):
        if isinstance(new, dict):
            return EasyDict(new)
    raise ConfigError(f"--set {key}: value {new_text!r} does not match the type of the "
                      f"current value {old!r} ({type(old).__name__})")


def cfg_from_list(cfg_list, config, check=True):
    """Apply ``--set KEY.SUB value KEY2 value2 ...`` to ``config`` in place, then check the whole
    config as :func:`cfg_from_yaml_file` does (``check``)."""
    flags = [item for item in cfg_list if isinstance(item, str) and item.startswith('--')]
    if flags:   # a tool whose --set takes the rest of the command line swallowed its later flags
        raise ConfigError(f"--set {' '.join(map(str, cfg_list))}: {flags[0]} is a command-line flag, not a config key "
                          f"or value: put --set last, after the other flags")
    if len(cfg_list) % 2 != 0:
        raise ConfigError(f"--set takes KEY VALUE pairs, got an odd number of items: {cfg_list}")
    for key, value in zip(cfg_list[0::2], cfg_list[1::2]):
        node = config
        parts = key.split('.')
        for depth, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                parent = '.'.join(parts[:depth]) or '<root>'
                valid = ', '.join(sorted(node)) if isinstance(node, dict) else '(not a section)'
                raise ConfigError(f"--set {key}: unknown key '{part}' under {parent}; valid keys: {valid}")
            if depth < len(parts) - 1:
                node = node[part]
        node[parts[-1]] = _coerce(key, node[parts[-1]], value)
    if check:
        from .config_schema import check_config
        check_config(config, {tuple(k.split('.')): '--set' for k in cfg_list[0::2]})
    return config


def set_experiment_names(config, cfg_file):
    """``TAG`` = file stem, ``EXP_GROUP_PATH`` = its folder under ``cfgs/`` (OpenPCDet's naming)."""
    path = resolve_config_path(cfg_file)
    config.TAG = path.stem
    try:
        group = path.parent.relative_to(CFG_ROOT)
    except ValueError:
        group = Path(path.parent.name)
    config.EXP_GROUP_PATH = group.as_posix()
    return config


def log_config_to_file(config, pre='cfg', logger=None):
    for key, val in config.items():
        if isinstance(val, dict):
            if logger is not None:
                logger.info(f'----------- {key} -----------')
            log_config_to_file(val, pre=f'{pre}.{key}', logger=logger)
        elif logger is not None:
            logger.info(f'{pre}.{key}: {val}')


cfg = EasyDict()
cfg.ROOT_DIR = ROOT_DIR
cfg.LOCAL_RANK = 0
