"""Train a tracker network (OpenPCDet's tools/train.py flags).

    python tools/train.py --cfg_file cfgs/synthetic_models/pillartrack_small_car.yaml
    torchrun --nproc_per_node 2 tools/train.py --launcher pytorch --cfg_file ...

Output: ``output/<EXP_GROUP_PATH>/<TAG>/<extra_tag>/`` with ``ckpt/checkpoint_epoch_N.pth``,
``train_<time>.log``, ``tensorboard/`` and ``train.lock``. A run whose ckpt folder already holds
checkpoints resumes from the newest usable one (model, optimizer, LR schedule, RNG states): killed
at any point (``kill -9`` included) and started again with the same command, a
``--fix_random_seed`` run ends with weights bitwise equal to an uninterrupted run's. A second
training on the same run folder refuses to start while the first runs (``train.lock``).
"""
import argparse
import copy

import pcdet_sot  # noqa: F401, I001  (first: the OpenMP wait policy before torch loads, pcdet_sot/utils/threads.py)
import torch

from pcdet_sot.config import cfg as default_cfg
from pcdet_sot.config import cfg_from_list, cfg_from_yaml_file, log_config_to_file, set_experiment_names
from pcdet_sot.datasets import load_data_to_device
from pcdet_sot.datasets.processor import data_info_from_config
from pcdet_sot.integrations.warm_start import warm_start
from pcdet_sot.models import build_network
from pcdet_sot.train_utils import build_optimizer, build_scheduler, train_model
from pcdet_sot.train_utils.run_lock import RunLock
from pcdet_sot.train_utils.train_loop import build_grad_scaler, create_tb_writer
from pcdet_sot.utils import checkpoint as ckpt_utils
from pcdet_sot.utils import common_utils
from pcdet_sot.utils.cpu_features import training_autocast
from pcdet_sot.utils.rng_state import resume_rng_state
from pcdet_sot.utils.threads import default_workers
from tool_utils import build_dataloader_or_hint, run_main


def parse_config(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cfg_file', type=str, required=True, help='model config (YAML)')
    parser.add_argument('--batch_size', type=int, default=None,
                        help='total batch size over all processes (default: BATCH_SIZE_PER_GPU x processes)')
    parser.add_argument('--epochs', type=int, default=None, help='default: OPTIMIZATION.NUM_EPOCHS')
    parser.add_argument('--workers', type=int, default=default_workers(),
                        help='dataloader workers per process (default: cores - 2, 1 to 4, 0 on one core: 1 on a '
                             '2-core machine, here %(default)s; docs/benchmarks.md "Training speed" times it)')
    parser.add_argument('--extra_tag', type=str, default='default', help='sub-folder of the run')
    parser.add_argument('--ckpt', type=str, default=None, help='resume from this checkpoint')
    parser.add_argument('--pretrained_model', type=str, default=None,
                        help='initial weights only: each module the checkpoint (ours or an OpenPCDet detector\'s) '
                             'holds whole, with equal shapes')
    parser.add_argument('--launcher', choices=['none', 'pytorch'], default='none')
    parser.add_argument('--fix_random_seed', action='store_true', help='seed 666 (+ rank) everywhere')
    parser.add_argument('--seed', type=int, default=666)
    parser.add_argument('--ckpt_save_interval', type=int, default=1, help='epochs between checkpoints')
    parser.add_argument('--max_ckpt_save_num', type=int, default=30, help='keep at most this many checkpoints')
    parser.add_argument('--use_amp', action='store_true',
                        help='autocast: bf16 on CPU (fp32 with a warning where the CPU has no AVX512-BF16 / AMX and '
                             'would emulate bf16), fp16 on CUDA')
    parser.add_argument('--sync_bn', action='store_true', help='SyncBatchNorm under --launcher pytorch')
    parser.add_argument('--max_iters_per_epoch', type=int, default=None, help='cut epochs short (smoke runs)')
    parser.add_argument('--output_root', type=str, default=None, help='default: <repo>/output')
    parser.add_argument('--set', dest='set_cfgs', default=None, nargs=argparse.REMAINDER,
                        help='override config keys: --set OPTIMIZATION.LR 0.001 ...')
    args = parser.parse_args(argv)
    cfg = copy.deepcopy(default_cfg)  # a fresh config per call: main() may run twice in one process
    cfg_from_yaml_file(args.cfg_file, cfg)
    set_experiment_names(cfg, args.cfg_file)
    if args.set_cfgs is not None:
        cfg_from_list(args.set_cfgs, cfg)
    return args, cfg


def main(argv=None):
    args, cfg = parse_config(argv)
    if args.launcher == 'none':
        dist_train, world_size, local_rank = False, 1, 0
    else:
        world_size, local_rank = common_utils.init_dist_pytorch()
        dist_train = True
    rank, _ = common_utils.get_dist_info()
    cfg.LOCAL_RANK = local_rank
    optim_cfg = cfg.OPTIMIZATION

    if args.batch_size is None:
        batch_size = int(optim_cfg.BATCH_SIZE_PER_GPU)
    else:
        if args.batch_size % world_size != 0:
            raise ValueError(f'--batch_size {args.batch_size} is not divisible by the {world_size} processes')
        batch_size = args.batch_size // world_size
    epochs = int(args.epochs if args.epochs is not None else optim_cfg.NUM_EPOCHS)
    if args.fix_random_seed:
        common_utils.set_random_seed(args.seed + rank)

    output_dir, logger = common_utils.open_run_dir(cfg, args.extra_tag, 'train_{}.log', args.output_root,
                                                   subdirs=('ckpt',), rank=rank)
    lock = RunLock(output_dir) if rank == 0 else None
    refusals = [r for r in common_utils.all_gather_objects(lock.acquire() if lock else None) if r]
    if refusals:  # every rank stops, not only rank 0
        raise RuntimeError(refusals[0])
    try:
        return train(args, cfg, output_dir, logger, dist_train, local_rank, batch_size, epochs)
    finally:
        if lock is not None:
            lock.release()


def train(args, cfg, output_dir, logger, dist_train, local_rank, batch_size, epochs):
    """The training of :func:`main`, run while rank 0 holds the run folder's lock."""
    rank, world_size = common_utils.get_dist_info()
    optim_cfg = cfg.OPTIMIZATION
    ckpt_dir = output_dir / 'ckpt'
    if rank == 0:
        ckpt_utils.remove_stale_temp_files(ckpt_dir)
    logger.info(f'processes: {world_size}, batch size per process: {batch_size}, epochs: {epochs}')
    for key, val in vars(args).items():
        logger.info(f'{key:20s} {val}')
    log_config_to_file(cfg, logger=logger)

    if torch.cuda.is_available():
        device = torch.device('cuda', local_rank % torch.cuda.device_count())
    else:
        device = torch.device('cpu')

    train_set, train_loader, train_sampler = build_dataloader_or_hint(
        args.cfg_file, cfg.DATA_CONFIG, 'train', batch_size=batch_size, dist=dist_train, workers=args.workers,
        logger=logger, seed=(args.seed + rank) if args.fix_random_seed else None)

    identity = ckpt_utils.model_identity(cfg)
    model = build_network(cfg.MODEL, data_info_from_config(cfg.DATA_CONFIG))
    if args.sync_bn and dist_train:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    model.to(device)
    if args.pretrained_model is not None:  # whole modules that fit, e.g. an OpenPCDet detector's VFE
        ckpt_utils.check_identity(ckpt_utils.load_checkpoint(args.pretrained_model), identity, args.pretrained_model)
        warm_start(model, args.pretrained_model, logger=logger)

    optimizer = build_optimizer(model, optim_cfg)
    iters_per_epoch = len(train_loader) if args.max_iters_per_epoch is None else \
        min(len(train_loader), args.max_iters_per_epoch)
    lr_scheduler = build_scheduler(optimizer, optim_cfg, iters_per_epoch, epochs)
    use_amp = training_autocast(device, args.use_amp or bool(optim_cfg.get('USE_AMP', False)), logger)
    scaler = build_grad_scaler(device, use_amp)

    resume = args.ckpt or ckpt_utils.find_latest_checkpoint(ckpt_dir)
    start_epoch, start_iter = 0, 0
    if resume is not None:
        start_epoch, start_iter, rng_states = ckpt_utils.restore_training_state(
            resume, model, optimizer, lr_scheduler, scaler, logger=logger, identity=identity)
        resume_rng_state(rng_states, train_loader, rank, world_size, logger)
    if start_epoch >= epochs:
        logger.info(f'{resume} already holds {start_epoch} of {epochs} epochs: nothing to train')

    model.train()
    if dist_train:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == 'cuda' else None,
            find_unused_parameters=bool(optim_cfg.get('FIND_UNUSED_PARAMETERS', False)))
    logger.info(f'model: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters; '
                f'{len(train_set)} training samples, {iters_per_epoch} iterations per epoch')

    tb_log = create_tb_writer(output_dir / 'tensorboard', logger)
    saved = train_model(model, optimizer, train_loader, lr_scheduler, optim_cfg, start_epoch, epochs, start_iter,
                        ckpt_dir, load_data_to_device, train_sampler=train_sampler, tb_log=tb_log,
                        ckpt_save_interval=args.ckpt_save_interval, max_ckpt_save_num=args.max_ckpt_save_num,
                        use_amp=use_amp, scaler=scaler, max_iters_per_epoch=args.max_iters_per_epoch,
                        logger=logger, identity=identity)
    if tb_log is not None:
        tb_log.close()
    logger.info(f'training done; checkpoints in {ckpt_dir}')
    common_utils.barrier()
    if dist_train:
        torch.distributed.destroy_process_group()
    return saved, output_dir


if __name__ == '__main__':
    run_main(main)
