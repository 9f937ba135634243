"""Two CPU processes (gloo): sharded evaluation equals the single-process one."""
import json
import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from pcdet_sot.tracking import evaluator
from pcdet_sot.tracking.baselines import ConstantVelocityTracker
from pcdet_sot.utils import common_utils
from toy_world import ToyFrames, toy_tracklets


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _world():
    frames = ToyFrames(num_sequences=3, objects_per_sequence=3, num_frames=8, seed=5)  # 9 tracklets
    return frames, toy_tracklets(frames)


def _eval_worker(rank, world_size, port, out_dir):
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size),
                      MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port))
    torch.set_num_threads(1)
    common_utils.init_dist_pytorch(backend='gloo')
    frames, tracklets = _world()
    local = evaluator.track_tracklets(ConstantVelocityTracker, frames, tracklets,
                                      common_utils.shard_indices(len(tracklets), rank, world_size), show_pbar=False)
    records, summary, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets, show_pbar=False)
    with open(os.path.join(out_dir, f'rank{rank}.json'), 'w') as f:
        json.dump({'local': local, 'records': records, 'summary': summary,
                   'dist_info': common_utils.get_dist_info()}, f)
    dist.destroy_process_group()


def test_two_process_evaluation_equals_single_process(tmp_path):
    frames, tracklets = _world()
    single_records, single_summary, _ = evaluator.evaluate(ConstantVelocityTracker, frames, tracklets,
                                                           show_pbar=False)
    mp.start_processes(_eval_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True,
                       start_method='spawn')
    outs = [json.loads((tmp_path / f'rank{r}.json').read_text()) for r in range(2)]
    assert [o['dist_info'] for o in outs] == [[0, 2], [1, 2]]
    # the shards were uneven (5 + 4 tracklets) and disjoint
    shard_tracklets = [{r['tracklet'] for r in o['local']} for o in outs]
    assert [len(s) for s in shard_tracklets] == [5, 4] and not shard_tracklets[0] & shard_tracklets[1]
    for out in outs:
        assert out['records'] == json.loads(json.dumps(single_records))
        assert out['summary'] == json.loads(json.dumps(single_summary))


def test_init_dist_pytorch_names_missing_variables(monkeypatch):
    for key in ('RANK', 'WORLD_SIZE', 'LOCAL_RANK', 'MASTER_ADDR', 'MASTER_PORT'):
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(RuntimeError, match='torchrun'):
        common_utils.init_dist_pytorch()


def test_dist_scripts_print_usage_without_arguments():
    import subprocess

    from pcdet_sot.config import ROOT_DIR

    for tool in ('train', 'test'):
        res = subprocess.run(['bash', str(ROOT_DIR / 'tools' / 'scripts' / f'dist_{tool}.sh')],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and 'usage:' in res.stderr and 'NUM_PROCESSES' in res.stderr


def test_torchrun_train_and_eval_with_two_cpu_processes(tmp_path):
    """tools/scripts/dist_{train,test}.sh: DDP training (gloo) for a few iterations, then a 2-process evaluation of 3 tracklets
    (uneven shards 2 + 1) equals the single-process evaluation record for record, the
    network's per-frame foreground scores included."""
    import subprocess
    import sys

    from pcdet_sot.config import ROOT_DIR
    from pcdet_sot.utils import checkpoint as ck
    from tiny_synthetic import make_tiny_dataset

    _, cfg_file = make_tiny_dataset(tmp_path)
    out = tmp_path / 'output'
    env = dict(os.environ, OMP_NUM_THREADS='1')
    scripts = ROOT_DIR / 'tools' / 'scripts'
    common = ['--cfg_file', str(cfg_file), '--output_root', str(out)]
    subprocess.run(['bash', str(scripts / 'dist_train.sh'), '2', *common, '--workers', '0', '--epochs', '1',
                    '--max_iters_per_epoch', '2', '--batch_size', '4', '--fix_random_seed'],
                   check=True, env=dict(env, PORT=str(_free_port())), cwd=tmp_path, timeout=300)
    run_dir = out / 'tiny_models' / 'tiny_car' / 'default'
    ckpt = run_dir / 'ckpt' / 'checkpoint_epoch_1.pth'
    state = ck.load_checkpoint(ckpt)
    assert state['it'] == 2 and not any(k.startswith('module.') for k in state['model_state'])
    log = next(run_dir.glob('train_*.log')).read_text()
    assert 'processes: 2, batch size per process: 2' in log

    flags = [*common, '--ckpt', str(ckpt), '--max_tracklets', '3']
    subprocess.run(['bash', str(scripts / 'dist_test.sh'), '2', *flags, '--eval_tag', 'dist'],
                   check=True, env=dict(env, PORT=str(_free_port())), cwd=tmp_path, timeout=300)
    subprocess.run([sys.executable, str(ROOT_DIR / 'tools' / 'test.py'), *flags, '--eval_tag', 'single'],
                   check=True, env=env, cwd=tmp_path, timeout=300)
    eval_dir = run_dir / 'eval' / 'epoch_1' / 'test'
    dist_records = json.loads((eval_dir / 'dist' / 'results.json').read_text())
    single_records = json.loads((eval_dir / 'single' / 'results.json').read_text())
    assert len({r['tracklet'] for r in single_records}) == 3
    assert sum(r['score'] is not None for r in single_records) == len(single_records) - 3
    assert dist_records == single_records
    dist_summary = json.loads((eval_dir / 'dist' / 'summary.json').read_text())
    single_summary = json.loads((eval_dir / 'single' / 'summary.json').read_text())
    assert dist_summary['world_size'] == 2 and single_summary['world_size'] == 1
    assert dist_summary['summary'] == single_summary['summary']
