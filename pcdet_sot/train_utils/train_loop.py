"""The epoch loop: forward, backward, gradient clipping, optional AMP, checkpoints.

The model's training forward takes a batch_dict and returns ``(loss, tb_dict, disp_dict)``
(see docs/architecture.md). With ``use_amp`` the forward runs under autocast: bfloat16 on
CPU, float16 with a GradScaler on CUDA.
"""
import importlib.util
import time
from contextlib import nullcontext
from pathlib import Path

import torch
import tqdm

from ..utils import checkpoint as ckpt_utils
from ..utils.common_utils import AverageMeter, all_gather_objects, get_dist_info
from ..utils.rng_state import capture_rng_state


def _device_of(model):
    return next(ckpt_utils.unwrap_model(model).parameters()).device


def autocast_context(device, use_amp):
    if not use_amp:
        return nullcontext()
    if device.type == 'cuda':
        return torch.autocast('cuda', dtype=torch.float16)
    return torch.autocast('cpu', dtype=torch.bfloat16)


def build_grad_scaler(device, use_amp):
    """A GradScaler for fp16 on CUDA; None otherwise (bf16 needs no loss scaling)."""
    if use_amp and device.type == 'cuda':
        return torch.amp.GradScaler('cuda')
    return None


def create_tb_writer(log_dir, logger=None):
    """A TensorBoard SummaryWriter on rank 0 when tensorboard is installed, else None."""
    rank, _ = get_dist_info()
    if rank != 0:
        return None
    if importlib.util.find_spec('tensorboard') is None:
        if logger is not None:
            logger.info('tensorboard is not installed: no TensorBoard scalars '
                        '(pip install -e ".[tensorboard]")')
        return None
    from torch.utils.tensorboard import SummaryWriter
    return SummaryWriter(log_dir=str(log_dir))


def train_one_epoch(model, optimizer, train_loader, lr_scheduler, accumulated_iter, optim_cfg,
                    load_data_to_device, tb_log=None, use_amp=False, scaler=None,
                    max_iters=None, epoch=0, show_pbar=True):
    """One pass over ``train_loader`` (at most ``max_iters`` batches).

    Returns ``(accumulated_iter, mean_loss)``: the iteration count after this epoch
    (``accumulated_iter`` + the batches run) and the mean training loss over those batches.
    """
    device = _device_of(model)
    grad_clip = float(optim_cfg.get('GRAD_NORM_CLIP', 0) or 0)
    total = len(train_loader) if max_iters is None else min(len(train_loader), max_iters)
    pbar = tqdm.tqdm(total=total, leave=False, desc=f'epoch {epoch} iters', dynamic_ncols=True,
                     disable=not show_pbar)
    loss_meter, time_meter = AverageMeter(), AverageMeter()
    model.train()
    end = time.time()
    for cur_it, batch_dict in enumerate(train_loader):
        if cur_it >= total:
            break
        load_data_to_device(batch_dict, device)
        optimizer.zero_grad(set_to_none=True)
        with autocast_context(device, use_amp):
            loss, tb_dict, disp_dict = model(batch_dict)
        if not torch.isfinite(loss):
            raise FloatingPointError(f'loss is {loss.item()} at epoch {epoch} iteration {cur_it}; '
                                     f'losses: {tb_dict}')
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.unscale_(optimizer)
        else:
            loss.backward()
        grad_norm = None
        if grad_clip > 0:
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        if scaler is not None:
            scaler.step(optimizer)
            scaler.update()
        else:
            optimizer.step()
        lr = optimizer.param_groups[0]['lr']
        lr_scheduler.step()
        accumulated_iter += 1

        loss_meter.update(loss.item())
        time_meter.update(time.time() - end)
        end = time.time()
        disp = {'loss': f'{loss.item():.4f}', 'lr': f'{lr:.2e}', 'sec/it': f'{time_meter.avg:.2f}'}
        disp.update({k: (f'{v:.4f}' if isinstance(v, float) else v) for k, v in (disp_dict or {}).items()})
        pbar.set_postfix(disp)
        pbar.update()
        if tb_log is not None:
            tb_log.add_scalar('train/loss', loss.item(), accumulated_iter)
            tb_log.add_scalar('meta_data/learning_rate', lr, accumulated_iter)
            if grad_norm is not None:
                tb_log.add_scalar('train/grad_norm', float(grad_norm), accumulated_iter)
            for key, val in (tb_dict or {}).items():
                if key != 'loss':  # written above
                    tb_log.add_scalar(f'train/{key}', float(val), accumulated_iter)
    pbar.close()
    return accumulated_iter, loss_meter.avg


def train_model(model, optimizer, train_loader, lr_scheduler, optim_cfg, start_epoch, total_epochs,
                start_iter, ckpt_save_dir, load_data_to_device, train_sampler=None, tb_log=None,
                ckpt_save_interval=1, max_ckpt_save_num=50, use_amp=False, scaler=None,
                max_iters_per_epoch=None, logger=None, identity=None):
    """Train epochs ``start_epoch + 1 .. total_epochs``; checkpoints on rank 0.

    A checkpoint is written every ``ckpt_save_interval`` epochs and after the last epoch,
    then older ones beyond ``max_ckpt_save_num`` are deleted. It holds every rank's RNG state at
    the epoch end (a list by rank, so a resume draws what an uninterrupted run draws) and ``identity``
    (:func:`pcdet_sot.utils.checkpoint.model_identity`). Returns the saved paths.
    """
    rank, _ = get_dist_info()
    accumulated_iter = start_iter
    saved = []
    ckpt_save_dir = Path(ckpt_save_dir)
    epochs = tqdm.trange(start_epoch, total_epochs, desc='epochs', dynamic_ncols=True,
                         disable=rank != 0)
    for cur_epoch in epochs:
        if train_sampler is not None and hasattr(train_sampler, 'set_epoch'):
            train_sampler.set_epoch(cur_epoch)
        t0 = time.time()
        accumulated_iter, mean_loss = train_one_epoch(
            model, optimizer, train_loader, lr_scheduler, accumulated_iter, optim_cfg,
            load_data_to_device, tb_log=tb_log, use_amp=use_amp, scaler=scaler,
            max_iters=max_iters_per_epoch, epoch=cur_epoch + 1, show_pbar=rank == 0)
        trained_epoch = cur_epoch + 1
        epochs.set_postfix(loss=f'{mean_loss:.4f}')
        if logger is not None:
            logger.info(f'epoch {trained_epoch}/{total_epochs}: mean loss {mean_loss:.4f}, '
                        f'{time.time() - t0:.1f} s, {accumulated_iter} iterations in total')
        if tb_log is not None:
            tb_log.add_scalar('train/epoch_loss', mean_loss, trained_epoch)
        if trained_epoch % ckpt_save_interval != 0 and trained_epoch != total_epochs:
            continue
        rng_states = all_gather_objects(capture_rng_state(train_loader))  # every rank takes part
        if rank == 0:
            state = ckpt_utils.checkpoint_state(model, optimizer, trained_epoch, accumulated_iter,
                                                lr_scheduler, scaler, identity=identity, rng_state=rng_states)
            path = ckpt_utils.save_checkpoint(state, ckpt_save_dir / f'checkpoint_epoch_{trained_epoch}.pth')
            saved.append(path)
            removed = ckpt_utils.prune_checkpoints(ckpt_save_dir, max_ckpt_save_num)
            if logger is not None:
                logger.info(f'saved {path}' + (f'; removed {[p.name for p in removed]}' if removed else ''))
    return saved
