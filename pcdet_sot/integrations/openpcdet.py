"""Interop with OpenPCDet and its forks, in both directions.

Ours into theirs: :func:`register_into` adds our VFE, MAP_TO_BEV and BACKBONE_2D classes to
the ``__all__`` dicts that an OpenPCDet-shaped package's ``Detector3DTemplate`` builds from
(``<pkg>.models.backbones_3d.vfe``, ``<pkg>.models.backbones_2d.map_to_bev``,
``<pkg>.models.backbones_2d``). The dicts are changed in place, so a detector built afterwards
finds the new names.

Theirs into ours: :func:`register_from_openpcdet` registers an OpenPCDet VFE or MAP_TO_BEV
class in our registry after checking that its constructor accepts the keyword arguments
:class:`~pcdet_sot.models.trackers.Tracker3DTemplate` passes. Call it from a
``pcdet_sot.plugins`` entry point to make the class nameable in our configs.
"""
import importlib
import inspect
import types

from .. import registry

# our family -> where OpenPCDet keeps the matching __all__ dict, relative to its top package
OPENPCDET_REGISTRIES = {
    'VFE': 'models.backbones_3d.vfe',
    'MAP_TO_BEV': 'models.backbones_2d.map_to_bev',
    'BACKBONE_2D': 'models.backbones_2d',
}

# The keyword arguments Tracker3DTemplate.build_<family> passes to the class (a test checks
# this against the tracker), and what the tracker reads from the built module afterwards.
TRACKER_BUILD_KWARGS = {
    'VFE': ('model_cfg', 'num_point_features', 'voxel_size', 'point_cloud_range', 'grid_size'),
    'MAP_TO_BEV': ('model_cfg', 'grid_size'),
}
TRACKER_READS = {
    'VFE': 'method get_output_feature_dim()',
    'MAP_TO_BEV': 'attribute num_bev_features',
}


def _import_package(pcdet):
    if isinstance(pcdet, str):
        return importlib.import_module(pcdet)
    if isinstance(pcdet, types.ModuleType):
        return pcdet
    raise TypeError(f"register_into needs an OpenPCDet-like package or its import name, got {type(pcdet).__name__}")


def _target_tables(package):
    """``{family: (dotted path of the __all__ dict, the dict)}`` inside ``package``."""
    tables = {}
    for family, subpath in OPENPCDET_REGISTRIES.items():
        dotted = f'{package.__name__}.{subpath}'
        try:
            module = importlib.import_module(dotted)
        except ModuleNotFoundError as err:
            if not (err.name and dotted.startswith(err.name) and err.name.startswith(package.__name__)):
                raise  # the package exists but one of its own imports failed: show that error as is
            raise ImportError(f"{package.__name__} is not laid out like OpenPCDet: cannot import {dotted} "
                              f"({err}); expected {', '.join(OPENPCDET_REGISTRIES.values())} under it") from err
        table = getattr(module, '__all__', None)
        if not isinstance(table, dict):
            raise TypeError(f"{dotted}.__all__ must be the dict of NAME -> class OpenPCDet builds from, "
                            f"got {type(table).__name__}")
        tables[family] = (f'{dotted}.__all__', table)
    return tables


def exportable_modules():
    """``{family: {name: class}}`` of ours that :func:`register_into` offers: the registered
    VFE, MAP_TO_BEV and BACKBONE_2D classes, base classes (``*Template``) left out."""
    return {family: {name: cls for name, cls in registry.get_family(family).items()
                     if not name.endswith('Template')}
            for family in OPENPCDET_REGISTRIES}


def _describe(obj):
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def register_into(pcdet, override=False, names=None, prefix=''):
    """Add our modules to the ``__all__`` registries of an OpenPCDet-like package.

    ``pcdet``: the package object or its import name (``'pcdet'``). ``names``: only these of
    our names (default: all of :func:`exportable_modules`). ``prefix``: prepended to each name
    in their registry (``'Sot'`` -> ``SotPillarVFE``), to sit next to their own modules of the
    same name. A name that their registry already holds for another class is a clash: nothing
    is inserted and a :class:`~pcdet_sot.registry.RegistryError` lists every clash, unless
    ``override=True``, which replaces their entries.

    Returns ``{registry path: {name: status}}``, status ``'inserted'``, ``'replaced'`` or
    ``'present'`` (the same class was already there).
    """
    package = _import_package(pcdet)
    ours = exportable_modules()
    if names is not None:
        names = list(names)
        offered = {n for table in ours.values() for n in table}
        unknown = [n for n in names if n not in offered]
        if unknown:
            raise registry.RegistryError(f"register_into: unknown module name(s) {unknown}; ours are "
                                         f"{', '.join(sorted(offered))}")
        ours = {family: {n: c for n, c in table.items() if n in names} for family, table in ours.items()}
    tables = _target_tables(package)

    plan, clashes = [], []
    for family, table in ours.items():
        path, theirs = tables[family]
        for name, cls in table.items():
            key = prefix + name
            if key not in theirs:
                status = 'inserted'
            elif theirs[key] is cls:
                status = 'present'
            else:
                status = 'replaced'
                clashes.append(f"{path}['{key}'] is {_describe(theirs[key])}")
            plan.append((path, theirs, key, cls, status))
    if clashes and not override:
        raise registry.RegistryError(
            f"register_into({package.__name__}): {len(clashes)} name(s) already taken: " + '; '.join(clashes)
            + ". Nothing was inserted. Pass prefix='...' to insert under other names, names=[...] to pick "
              "modules, or override=True to replace theirs.")

    report = {path: {} for path, _ in tables.values()}
    for path, theirs, key, cls, status in plan:
        theirs[key] = cls
        report[path][key] = status
    return report


def _check_constructor(family, cls):
    passed = TRACKER_BUILD_KWARGS[family]
    params = inspect.signature(cls).parameters.values()
    if any(p.kind is p.VAR_KEYWORD for p in params):
        accepted = set(passed)
    else:
        accepted = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    required = {p.name for p in params if p.default is p.empty
                and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    problems = []
    if set(passed) - accepted:
        problems.append(f"does not accept {sorted(set(passed) - accepted)} (and has no **kwargs)")
    if required - set(passed):
        problems.append(f"requires {sorted(required - set(passed))}, which the tracker does not pass")
    if problems:
        raise TypeError(f"{_describe(cls)} cannot be built as our {family}: its constructor "
                        f"{' and '.join(problems)}; Tracker3DTemplate calls it with {list(passed)}")


def register_from_openpcdet(family, cls, name=None, override=False, config_keys=None):
    """Register an OpenPCDet-convention class (``VFE`` or ``MAP_TO_BEV``) in our registry.

    The class must take OpenPCDet's constructor keywords (checked here against
    :data:`TRACKER_BUILD_KWARGS`) and map OpenPCDet's batch_dict keys (``voxels``,
    ``voxel_num_points``, ``voxel_coords`` -> ``pillar_features`` for a VFE;
    ``pillar_features``, ``voxel_coords``, ``batch_size`` -> ``spatial_features`` for a
    MAP_TO_BEV), which our tracker runs on each of the template and search branch dicts.
    ``name`` defaults to the class name; pass another one when ours has the same name (their
    ``PillarVFE`` next to ours). ``config_keys``: the keys its config section may hold
    (:mod:`pcdet_sot.config_schema`; without them the section is not checked). Returns ``cls``.
    """
    if family not in TRACKER_BUILD_KWARGS:
        raise registry.RegistryError(
            f"register_from_openpcdet supports {', '.join(TRACKER_BUILD_KWARGS)}, not '{family}': OpenPCDet's "
            f"2D backbones write one 'spatial_features_2d' map while our BACKBONE_2D must write "
            f"'multi_scale_features' and expose num_channels_per_level / feature_strides; wrap such a class "
            f"in an adapter and use pcdet_sot.registry.register")
    if not isinstance(cls, type):
        raise TypeError(f"register_from_openpcdet needs a class, got {cls!r}")
    _check_constructor(family, cls)
    if family == 'VFE' and not callable(getattr(cls, 'get_output_feature_dim', None)):
        raise TypeError(f"{_describe(cls)} has no get_output_feature_dim(); the tracker reads "
                        f"{TRACKER_READS['VFE']} to size MAP_TO_BEV")
    return registry.register(family, name, cls, override=override, config_keys=config_keys)
