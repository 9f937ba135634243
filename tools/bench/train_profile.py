"""Where a training step's time goes (bench_train.py ``--parts profile``): torch.profiler over a few
steps at one thread, each op's self CPU time given to the model module it ran in, its backward to the
module whose forward made it (the autograd node's sequence number), and the data pipeline's parts
timed by wall clock.

Scopes of the step: ``vfe``, ``map_to_bev``, ``backbone_2d``, ``neck`` (their forward calls, both
branches), ``head`` (the head's network), ``loss`` (target cells, matching, the set loss),
``optimizer`` (``zero_grad`` and ``step``), ``backward`` (autograd's own work that no forward op
made, e.g. gradient accumulation) and ``other`` (to tensors, the step's Python). Data pipeline
parts: ``scan read``, ``crop`` (template and search crops, augmentation included), ``pillarize``,
``collate`` and ``other`` (sampling, targets).
"""
import contextlib
import time
from collections import defaultdict

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from pcdet_sot.datasets import load_data_to_device

MODULES = ('vfe', 'map_to_bev', 'backbone_2d', 'neck')
SCOPES = MODULES + ('head', 'loss', 'optimizer')
DATA_PARTS = ('scan read', 'crop', 'pillarize', 'collate')


@contextlib.contextmanager
def _patched(obj, name, wrap):
    """``obj.name`` replaced by ``wrap(obj.name)`` as an attribute of ``obj`` itself (an instance or
    a class), restored on exit."""
    had = name in vars(obj)
    saved = vars(obj).get(name)
    setattr(obj, name, wrap(getattr(obj, name)))
    try:
        yield
    finally:
        if had:
            setattr(obj, name, saved)
        else:
            delattr(obj, name)


def _scoped(scope):
    def wrap(fn):
        def run(*args, **kwargs):
            with record_function(scope):
                return fn(*args, **kwargs)
        return run
    return wrap


@contextlib.contextmanager
def module_scopes(model):
    """Every forward of the :data:`MODULES`, the head's network and its loss inside a
    ``record_function`` of its scope name."""
    with contextlib.ExitStack() as stack:
        for name in MODULES:
            stack.enter_context(_patched(getattr(model, name), 'forward', _scoped(name)))
        stack.enter_context(_patched(model.head, 'network', _scoped('head')))
        stack.enter_context(_patched(model.head, 'get_loss', _scoped('loss')))
        yield


def scoped_step(model, optimizer, batch):
    """One training iteration (forward, loss, backward, optimizer step) in scopes."""
    with record_function('other'):
        batch = load_data_to_device(batch, torch.device('cpu'))
        with record_function('optimizer'):
            optimizer.zero_grad(set_to_none=True)
        loss, _, _ = model(batch)
        with record_function('backward'):
            loss.backward()
        with record_function('optimizer'):
            optimizer.step()


def _scope_of(event, names):
    while event is not None and event.name not in names:
        event = event.cpu_parent
    return None if event is None else event.name


def attribute(events):
    """``{(scope, 'forward' | 'backward'): self CPU us}`` of profiler ``events``: a forward op to
    the innermost scope it ran in; an op under an autograd node (``evaluate_function``) to the
    scope of the forward op that made that node (same sequence number), else to ``backward``."""
    names = set(SCOPES) | {'backward', 'other'}
    made_in = {}
    for ev in events:
        if ev.sequence_nr is not None and ev.sequence_nr >= 0 and not ev.name.startswith('autograd::'):
            scope = _scope_of(ev, names)
            if scope not in (None, 'backward'):
                made_in.setdefault(ev.sequence_nr, scope)
    totals = defaultdict(float)
    for ev in events:
        node = ev
        while node is not None and not node.name.startswith('autograd::engine::evaluate_function'):
            node = node.cpu_parent
        if node is not None:
            totals[(made_in.get(node.sequence_nr, 'backward'), 'backward')] += ev.self_cpu_time_total
        else:
            totals[(_scope_of(ev, names) or 'other', 'forward')] += ev.self_cpu_time_total
    return dict(totals)


def profile_steps(model, optimizer, batches, warmup=3):
    """Train ``warmup`` steps, then profile one step per remaining batch. Returns the attribution
    (:func:`attribute`), the profiler's op averages, and the wall s per step under the profiler."""
    for batch in batches[:warmup]:
        scoped_step(model, optimizer, batch)
    with module_scopes(model):
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            start = time.perf_counter()
            for batch in batches[warmup:]:
                scoped_step(model, optimizer, batch)
            wall = (time.perf_counter() - start) / len(batches[warmup:])
    return attribute(prof.events()), prof.key_averages(), wall


@contextlib.contextmanager
def timed_pipeline(dataset):
    """Wall seconds of the data pipeline's :data:`DATA_PARTS` while the context is open, in the
    dict it yields (scan reads: the frame dataset's ``get_points``; crops: the processor's crops and
    the augmented search crop; pillarize: the pillarizer; collate: the dataset's collate)."""
    spent, active = defaultdict(float), set()

    def timer(part):
        def wrap(fn):
            def run(*args, **kwargs):
                if part in active:   # a scan read inside the crop cache's region: counted once
                    return fn(*args, **kwargs)
                active.add(part)
                start = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                finally:
                    spent[part] += time.perf_counter() - start
                    active.discard(part)
            return run
        return wrap

    proc = dataset.processor
    with contextlib.ExitStack() as stack:
        for obj, name, part in ((dataset.frame_dataset, 'get_points', 'scan read'),
                                (proc, 'crop_template', 'crop'), (proc, 'crop_search', 'crop'),
                                (dataset, '_augmented_search', 'crop'), (proc, 'pillarizer', 'pillarize')):
            stack.enter_context(_patched(obj, name, timer(part)))
        if dataset.crop_cache is not None:
            stack.enter_context(_patched(dataset.crop_cache, 'region', timer('scan read')))
        yield spent


def pipeline_parts(dataset, batch_size, batches, seed=0):
    """Draw ``batches`` batches of ``batch_size`` training pairs in the main process (sampling as a
    DataLoader with no worker does). Returns the batches and ``{part: s per batch}`` with ``other``
    and ``total``."""
    dataset.set_seed(seed)
    out = []
    with timed_pipeline(dataset) as spent:
        start = time.perf_counter()
        for b in range(batches):
            samples = [dataset[(b * batch_size + i) % len(dataset)] for i in range(batch_size)]
            t0 = time.perf_counter()
            out.append(dataset.collate_batch(samples))
            spent['collate'] += time.perf_counter() - t0
        total = time.perf_counter() - start
    parts = {part: spent[part] / batches for part in DATA_PARTS}
    parts['other'] = total / batches - sum(parts.values())
    parts['total'] = total / batches
    return out, parts


def profile_rows(attr, steps, data_parts):
    """Table rows ``(part, forward ms, backward ms, ms per step, share)`` per step of the loop with no
    worker: the data pipeline's parts, then the step's scopes; shares of their sum."""
    ms = {key: us / 1e3 / steps for key, us in attr.items()}
    rows = [(f'data: {part}', None, None, data_parts[part] * 1e3) for part in DATA_PARTS + ('other',)]
    for scope in SCOPES + ('backward', 'other'):
        fwd, bwd = ms.get((scope, 'forward'), 0.0), ms.get((scope, 'backward'), 0.0)
        split = scope in MODULES + ('head', 'loss')   # the others have no forward / backward of their own
        rows.append((scope, fwd if split else None, bwd if split else None, fwd + bwd))
    total = sum(r[3] for r in rows)
    return [r + (r[3] / total,) for r in rows], total


def render_rows(rows):
    """Markdown rows of :func:`profile_rows`."""
    def cell(v):
        return '' if v is None else f'{v:.1f}'
    return [f'| {name} | {cell(f)} | {cell(b)} | {t:.1f} | {share * 100:.1f} % |' for name, f, b, t, share in rows]


def top_ops(averages, steps, count=15):
    """Markdown rows ``op | self ms per step | calls per step`` of the ``count`` ops of most self CPU."""
    ranked = sorted(averages, key=lambda a: a.self_cpu_time_total, reverse=True)[:count]
    return [f'| {a.key[:60]} | {a.self_cpu_time_total / 1e3 / steps:.2f} | {a.count / steps:.0f} |' for a in ranked]


# -- the step's speed-ups, each with its old form (bench_train.py --parts speedups) ------------------
def _dense_vfe_forward(self, batch_dict, **kwargs):
    """PillarVFE.forward before the valid-points training path: the PFN on every slot."""
    features, mask = self.point_features(batch_dict)
    for pfn in self.pfn_layers:
        features = pfn(features, mask)
    batch_dict['pillar_features'] = features.squeeze(1)
    return batch_dict


def _conv_mlp_forward(self, x, height, width):
    """DWConvMlp.forward before the one-cell form: the depthwise conv on every map."""
    from pcdet_sot.models.model_utils.conv_tokens import tokens_to_map
    x = self.fc1(x)
    x = self.dwconv(tokens_to_map(x, height, width)).flatten(2).transpose(1, 2)
    x = self.drop(self.act(x))
    return self.drop(self.fc2(x))


@contextlib.contextmanager
def old_forms(names):
    """The old form of each speed-up in ``names`` (``sparse_vfe``, ``one_cell_dwconv``) while open;
    ``fused_adam`` is the optimizer's (:func:`optimizer_for`)."""
    from pcdet_sot.models.backbones_2d.pvt_v2 import DWConvMlp
    from pcdet_sot.models.vfe.pillar_vfe import PillarVFE
    with contextlib.ExitStack() as stack:
        for name, cls, attr, old in (('sparse_vfe', PillarVFE, 'forward', _dense_vfe_forward),
                                     ('one_cell_dwconv', DWConvMlp, 'forward', _conv_mlp_forward)):
            if name in names:
                stack.enter_context(_patched(cls, attr, lambda _fn, old=old: old))
        yield


SPEEDUPS = ('fused_adam', 'one_cell_dwconv', 'sparse_vfe')


def optimizer_for(model, optim_cfg, old):
    """The config's optimizer; with ``fused_adam`` in ``old``, torch's per-tensor loop instead."""
    from pcdet_sot.train_utils import build_optimizer
    optimizer = build_optimizer(model, optim_cfg)
    if 'fused_adam' in old:
        for group in optimizer.param_groups:
            group['fused'] = None
    return optimizer


def cumulative_variants():
    """``(label, old forms)``: all old, then each speed-up of :data:`SPEEDUPS` added in turn."""
    return [('before' if i == 0 else '+' + SPEEDUPS[i - 1], set(SPEEDUPS[i:])) for i in range(len(SPEEDUPS) + 1)]


def speedup_steps(cfg, batches, warmup=2, seed=0):
    """Each variant of :func:`cumulative_variants` trains its own copy of one initialisation on
    ``batches``, one step each per batch in a random order (interleaved), the RNG seeded alike before
    each step (drop path). Returns ``{label: (median
    s per step after warmup, [loss per step])}``."""
    import copy
    import random

    from pcdet_sot.datasets.processor import data_info_from_config
    from pcdet_sot.models import build_network

    runs = {}
    for label, old in cumulative_variants():
        torch.manual_seed(seed)
        model = build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG)).train()
        runs[label] = (model, optimizer_for(model, cfg.OPTIMIZATION, old), old, [], [])
    rng = random.Random(seed)
    for i, batch in enumerate(batches):
        order = list(runs)
        rng.shuffle(order)
        for label in order:
            model, optimizer, old, times, losses = runs[label]
            own = load_data_to_device(copy.deepcopy(batch), torch.device('cpu'))
            torch.manual_seed(seed + i)   # the same drop-path draws in every variant
            with old_forms(old):
                start = time.perf_counter()
                optimizer.zero_grad(set_to_none=True)
                loss = model(own)[0]
                loss.backward()
                optimizer.step()
                spent = time.perf_counter() - start
            losses.append(loss.item())
            if i >= warmup:
                times.append(spent)
    return {label: (sorted(run[3])[len(run[3]) // 2], run[4]) for label, run in runs.items()}
