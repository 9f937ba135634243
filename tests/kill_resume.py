"""tools/train.py as a subprocess that can be killed with SIGKILL and run again (the exact-resume
checks of tests/test_faults_resume.py and tools/bench/bench_reliability.py)."""
import os
import signal
import subprocess
import sys
import time

import torch

from pcdet_sot.config import ROOT_DIR
from pcdet_sot.utils import checkpoint as ck

EPOCHS, ITERS = 4, 2


def train_command(cfg_file, output_root, extra_tag, epochs=EPOCHS, iters=ITERS):
    return [sys.executable, str(ROOT_DIR / 'tools' / 'train.py'), '--cfg_file', str(cfg_file),
            '--output_root', str(output_root), '--extra_tag', extra_tag, '--workers', '0', '--fix_random_seed',
            '--epochs', str(epochs), '--max_iters_per_epoch', str(iters), '--max_ckpt_save_num', '2']


def train_env():
    """This checkout's pcdet_sot first on the path; one thread, so two runs compute alike."""
    path = os.pathsep.join(p for p in (str(ROOT_DIR), os.environ.get('PYTHONPATH')) if p)
    return dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS='1')


def start(cmd, log):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=train_env(), cwd=ROOT_DIR)


def run_to_end(cmd, log_path, timeout=600):
    with open(log_path, 'ab') as log:
        proc = start(cmd, log)
        if proc.wait(timeout=timeout) != 0:
            raise RuntimeError(f'{" ".join(cmd)} exited with {proc.returncode}; see {log_path}')


def run_and_kill(cmd, log_path, until, poll_s=0.01, timeout=600):
    """Start ``cmd`` and SIGKILL it as soon as ``until()`` is true; returns False when the run
    ended before that (then nothing was killed)."""
    with open(log_path, 'ab') as log:
        proc = start(cmd, log)
        t_end = time.monotonic() + timeout
        while proc.poll() is None and not until():
            if time.monotonic() > t_end:
                proc.kill()
                raise TimeoutError(f'{" ".join(cmd)} ran past {timeout} s; see {log_path}')
            time.sleep(poll_s)
        if proc.poll() is not None:
            return False
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True


def final_weights(ckpt_dir, epochs=EPOCHS):
    return ck.load_checkpoint(ckpt_dir / f'checkpoint_epoch_{epochs}.pth')['model_state']


def bitwise_equal(a, b):
    """Same names, dtypes, shapes and bytes."""
    return list(a) == list(b) and all(
        a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
        and torch.equal(a[k].reshape(-1).view(torch.uint8), b[k].reshape(-1).view(torch.uint8)) for k in a)
