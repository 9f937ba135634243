"""One side of tools/bench/bench_commits.py: a long-lived process that imports pcdet_sot from the
tree it is given, builds trackers through the public API that every compared commit has
(``pcdet_sot.build_tracker``, ``OnlineTracker``, ``track_batch``) and times frames on request.

    python tools/bench/commit_worker.py <tree>      (run with cwd=<tree>; the driver starts it)

It speaks JSON lines: one request per line on stdin, one reply per line on the stdout it had when
it started (its own prints and logs go to stderr, so they cannot garble a reply). Requests:
``setup`` (the scan file, the entries, warm-up frames, optional ``hooks``: Python source run
once in this process after pcdet_sot is imported, e.g. a test's perturbation), ``time`` (one
block of frames of one entry: the seconds of each), ``parity`` (fresh trackers started at the
given boxes take one step on the scan: their boxes and scores), ``quit``. Every reply has
``ok``; a failed request answers ``ok: false`` with the traceback and the worker goes on.

This file imports nothing from the tree it runs in but pcdet_sot, so the same worker serves an
old commit's tree and this checkout. :class:`Worker` is the driver's end (it starts this file).
"""
import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

OPS = ('setup', 'time', 'parity')   # the requests besides quit


def _protocol_stream():
    """The stdout this process started with, for replies; fd 1 then points to stderr."""
    stream = os.fdopen(os.dup(1), 'w', buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return stream


class Side:
    """The trackers of one tree, by entry name."""

    def __init__(self, tree):
        self.tree = Path(tree).resolve()
        sys.path.insert(0, str(self.tree))
        import pcdet_sot   # first: its OpenMP wait policy before torch loads
        import numpy as np
        import torch
        from pcdet_sot.tracking.online_tracker import OnlineTracker, track_batch

        here = Path(pcdet_sot.__file__).resolve()
        if not here.is_relative_to(self.tree):
            raise ImportError(f'pcdet_sot came from {here}, not from the tree {self.tree}')
        self.pcdet_sot, self.np, self.torch = pcdet_sot, np, torch
        self.OnlineTracker, self.track_batch = OnlineTracker, track_batch
        self.entries, self.points, self.boxes = {}, None, None

    def hello(self):
        return dict(file=self.pcdet_sot.__file__, threads=self.torch.get_num_threads(),
                    version=getattr(self.pcdet_sot, '__version__', None),
                    omp=os.environ.get('OMP_NUM_THREADS'), wait_policy=os.environ.get('OMP_WAIT_POLICY'))

    def tracker(self, entry, ckpt):
        """A batch-1 tracker of ``entry`` with the weights ``ckpt``, as a user builds it."""
        return self.pcdet_sot.build_tracker(entry['cfg'], ckpt, device='cpu', set_cfgs=entry.get('set_cfgs'))

    def more_like(self, tracker, count):
        """``count`` trackers sharing ``tracker``'s model, processor and runner."""
        return [self.OnlineTracker(tracker.model, tracker.processor, tracker.template_mode, runner=tracker.runner)
                for _ in range(count)]

    def setup(self, scan, entries, warmup=0, hooks=None):
        for code in hooks or ():
            exec(compile(code, '<bench_commits hook>', 'exec'), {'__name__': 'bench_commits_hook'})
        data = self.np.load(scan)
        self.points, self.boxes, box = data['points'], data['boxes'], data['box']
        for entry in entries:
            first = self.tracker(entry, entry['ckpt'])
            objects = int(entry['objects'])
            trackers = [first] + self.more_like(first, objects - 1)
            if objects > 1 and hasattr(first.runner, 'prepare'):
                first.runner.prepare((objects,))
            for i, tracker in enumerate(trackers):
                tracker.init(self.points, box if objects == 1 else self.boxes[i % len(self.boxes)])
            twin = first if entry.get('parity_ckpt') is None else self.tracker(entry, entry['parity_ckpt'])
            if objects > 1 and twin is not first and hasattr(twin.runner, 'prepare'):
                twin.runner.prepare((objects,))
            self.entries[entry['name']] = dict(trackers=trackers, twin=twin, objects=objects)
            for _ in range(int(warmup)):
                self.step(entry['name'])
        return {}

    def step(self, name):
        trackers = self.entries[name]['trackers']
        if len(trackers) == 1:
            trackers[0].track(self.points)
        else:
            self.track_batch(trackers, [self.points] * len(trackers))

    def time(self, name, frames):
        times = []
        for _ in range(int(frames)):
            start = time.perf_counter()
            self.step(name)
            times.append(time.perf_counter() - start)
        return dict(times=times)

    def parity(self, name, boxes):
        """Fresh trackers (on the parity twin's runner) started at ``boxes``, one step each:
        one ``track`` per box for a one-object entry, one ``track_batch`` of all for a batch."""
        entry = self.entries[name]
        trackers = self.more_like(entry['twin'], len(boxes))
        for tracker, box in zip(trackers, boxes):
            tracker.init(self.points, self.np.asarray(box, dtype=self.np.float32))
        if entry['objects'] == 1:
            out = [tracker.track(self.points) for tracker in trackers]
        else:
            out = self.track_batch(trackers, [self.points] * len(trackers))
        return dict(boxes=self.np.asarray(out, dtype=self.np.float64).reshape(-1, 7).tolist(),
                    scores=[None if t.last_score is None else float(t.last_score) for t in trackers],
                    status=[str(t.last_status) for t in trackers])


class Worker:
    """The driver's end of one side's worker process (this file run in ``tree``): ``request(op,
    **fields)`` -> its reply (raises on a failed one); stderr goes to ``log_dir``."""

    def __init__(self, side, tree, threads, log_dir):
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), OMP_WAIT_POLICY='PASSIVE')
        env.pop('PYTHONPATH', None)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.side, self.tree = side, Path(tree).resolve()
        self.log = log_dir / f'{side}_{threads}threads.log'
        with open(self.log, 'w') as log:
            self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), str(self.tree)], cwd=self.tree,
                                         env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True)
        self.hello = self.read()
        if not Path(self.hello['file']).resolve().is_relative_to(self.tree):
            raise RuntimeError(f"{side}: pcdet_sot came from {self.hello['file']}, not from {self.tree}")

    def send(self, op, **fields):
        self.proc.stdin.write(json.dumps(dict(op=op, **fields)) + '\n')
        self.proc.stdin.flush()

    def read(self):
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f'{self.side} worker ended (see {self.log}):\n{self.log.read_text()[-2000:]}')
        reply = json.loads(line)
        if not reply.pop('ok'):
            raise RuntimeError(f"{self.side} worker ({self.tree}): {reply['error']}")
        return reply

    def request(self, op, **fields):
        self.send(op, **fields)
        return self.read()

    def close(self):
        if self.proc.poll() is None:
            self.send('quit')
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def serve(tree):
    """Answer requests until ``quit`` or the end of stdin."""
    out = _protocol_stream()
    try:
        side = Side(tree)
        out.write(json.dumps(dict(ok=True, **side.hello())) + '\n')
    except Exception:   # the driver reads the reason; nothing else can run here
        out.write(json.dumps(dict(ok=False, error=traceback.format_exc())) + '\n')
        return 1
    for line in sys.stdin:
        request = json.loads(line)
        op = request.pop('op')
        if op == 'quit':
            break
        try:
            if op not in OPS:
                raise ValueError(f'unknown request {op!r}; valid: {", ".join(OPS)}')
            reply = dict(ok=True, **getattr(side, op)(**request))
        except Exception:   # one failed request is reported, the worker stays up
            reply = dict(ok=False, error=traceback.format_exc())
        out.write(json.dumps(reply) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(serve(sys.argv[1]))
