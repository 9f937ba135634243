"""One training per run folder: an exclusive ``flock`` on ``<run folder>/train.lock``.

The kernel drops the lock when its process ends, however it ends (``kill -9`` included), so a
crashed run never leaves the folder locked; the file itself stays and names the last holder
(pid and host), which the refusal message quotes. flock is per host: two machines writing to
one network folder are not kept apart.
"""
import fcntl
import os
import socket
from pathlib import Path

LOCK_NAME = 'train.lock'


class RunLock:
    """``acquire()`` -> None or the refusal message; ``release()``; also a context manager that raises."""

    def __init__(self, run_dir):
        self.path = Path(run_dir) / LOCK_NAME
        self._file = None

    def acquire(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(self.path, 'a+')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or 'unknown'
            f.close()
            return (f'{self.path.parent} is in use by another training (holder: {holder}; lock file '
                    f'{self.path}): wait for it to end, or train into another folder (--extra_tag)')
        f.seek(0)
        f.truncate()
        f.write(f'pid {os.getpid()} on {socket.gethostname()}\n')
        f.flush()
        self._file = f
        return None

    def release(self):
        if self._file is not None:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def __enter__(self):
        refusal = self.acquire()
        if refusal is not None:
            raise RuntimeError(refusal)
        return self

    def __exit__(self, *exc):
        self.release()
