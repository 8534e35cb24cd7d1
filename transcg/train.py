"""DFNet training: the paper's schedule, resumable, CSV + TensorBoard logs, DDP under torchrun.

Defaults are the paper's (AdamW, lr 1e-3, MultiStepLR ×0.2 at epochs 5/15/25/35, 40 epochs,
batch 32). Every value lives in :class:`transcg.train_config.TrainConfig` and can be overridden
from the command line or a JSON file (``scripts/train_dfnet.py``). Under ``torchrun``
(``WORLD_SIZE`` > 1) each process trains on its shard (DistributedSampler) with
DistributedDataParallel: NCCL on CUDA, gloo on CPU; ``batch_size`` is the global batch, split
evenly over the processes.

CPU training (2 cores cannot run the paper's schedule at 320×240): ``crop_size`` trains on random
windows (DFNet is fully convolutional; evaluation stays at the full working size), ``precision``
"auto" runs the forward pass under bf16 autocast where the CPU has native bf16 (AMX/AVX512_BF16,
see :mod:`transcg.cpu`) and in fp32 elsewhere, ``channels_last`` uses NHWC activations, and
``cache_dir`` keeps decoded, resized samples. ``scripts/bench_dfnet.py --train`` measures each.
On a machine whose cores are busy with other work, ``threads=1`` (and ``OMP_WAIT_POLICY=PASSIVE``,
which ``scripts/train_dfnet.py`` sets) avoids OpenMP threads spinning while they wait for a
descheduled peer: measured here 9.6 s per 16-crop step at 1 thread against 82 s at 2 spinning
threads, with a dataset generation and grasp trials running beside it.
Checkpoints are chosen on ``eval_split="val"``: ``val_fraction`` of the training scenes, held out.
Before every evaluation (and after the last epoch) BatchNorm's running statistics are recomputed on
``bn_recalibration_frames`` full-size training frames (:mod:`transcg.batchnorm`): trained on crops,
the running averages describe crops, and the saved weights would carry them.

Outputs in ``out_dir``: ``log.csv`` (one row per epoch, :mod:`transcg.train_log`), ``tb/``
(TensorBoard), ``checkpoints/`` (resumable, see :mod:`transcg.checkpoint`), ``last.safetensors``
and ``best.safetensors`` (the weights of the last and the best-RMSE epoch, each with its config
JSON beside it).
"""

from __future__ import annotations

import bisect
import json
import math
import os
import time
from collections import Counter
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, Subset

from transcg.batchnorm import recalibrate_batchnorm
from transcg.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from transcg.cpu import resolve_precision
from transcg.training_data import DatasetUnion, TransCGDataset
from transcg.loss import DFNetLoss
from transcg.metrics import MetricAccumulator
from transcg.gated_dfnet import GatedHeightDFNet
from transcg.model import DFNet
from transcg.train_config import TrainConfig
from transcg.train_log import read_log, write_log
from transcg.weights_io import load_dfnet, save_weights


def _distributed() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment; (0, 1, 0) otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _device(config: TrainConfig, local_rank: int) -> torch.device:
    name = config.device
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", local_rank)
    return torch.device(name)


def _common(config: TrainConfig) -> dict:
    """The dataset arguments every split of a run shares."""
    return dict(cameras=config.cameras, scene_types=config.scene_types, image_size=config.image_size,
                depth_min=config.depth_min, depth_max=config.depth_max, seed=config.seed,
                val_fraction=config.val_fraction, loss_region=config.loss_region,
                with_plane=config.needs_plane())


def _roots_and_caches(config: TrainConfig) -> list[tuple[str, str | None]]:
    """(dataset root, its decoded cache folder) for ``data_root`` and each of ``extra_data_roots``."""
    roots = (config.data_root, *config.extra_data_roots)
    caches = [config.cache_dir] + [None if config.cache_dir is None else str(Path(config.cache_dir) / Path(r).name)
                                   for r in config.extra_data_roots]
    return list(zip(roots, caches))


def _datasets(config: TrainConfig):
    """(train, evaluation) datasets over ``data_root`` and ``extra_data_roots``; evaluation is None
    without an evaluation split."""
    common, parts = _common(config), _roots_and_caches(config)
    train = DatasetUnion([TransCGDataset(root, split="train", augment=None if config.augment else False,
                                         crop_size=config.crop_size, cache_dir=cache,
                                         mask_crop_prob=config.mask_crop_prob, **common)
                          for root, cache in parts])
    if len(train) == 0:
        raise ValueError(f"{', '.join(r for r, _ in parts)}: the train split has no samples")
    evaluation = None
    if config.eval_split and config.eval_every:
        # the test split is data_root's alone, so that a run's test figures stay the benchmark dataset's
        eval_parts = parts if config.eval_split == "val" else parts[:1]
        evaluation = DatasetUnion([TransCGDataset(root, split=config.eval_split, augment=False, cache_dir=cache,
                                                  **common) for root, cache in eval_parts])
        evaluation = evaluation if len(evaluation) else None
    return train, evaluation


def calibration_set(config: TrainConfig):
    """The full-size, unaugmented training frames BatchNorm is recalibrated on
    (``bn_recalibration_frames`` of them, evenly spaced over every part), or None when that is 0."""
    if not config.bn_recalibration_frames:
        return None
    frames = DatasetUnion([TransCGDataset(root, split="train", augment=False, cache_dir=cache, **_common(config))
                           for root, cache in _roots_and_caches(config)])
    count = min(config.bn_recalibration_frames, len(frames))
    return Subset(frames, [round(i * (len(frames) - 1) / max(count - 1, 1)) for i in range(count)])


def recalibrate(model, frames, device, batch_size: int) -> int:
    """Recompute ``model``'s BatchNorm statistics on ``frames`` (:func:`transcg.batchnorm.recalibrate_batchnorm`,
    fp32, the inference path); returns the number of frames."""
    batches = (_to_device(b, device) for b in DataLoader(frames, batch_size=batch_size))
    return recalibrate_batchnorm(model, batches, lambda m, b: m(b["rgb"], b["depth"], **model_inputs(m, b)))


def _best_rule(config: TrainConfig) -> str:
    """How a run's best RMSE is scored (the BatchNorm statistics, the datasets whose validation
    scenes score it): a best kept under another rule is not comparable."""
    roots = ",".join(Path(r).name for r in (config.data_root, *config.extra_data_roots))
    return f"bn_recalibration_frames={config.bn_recalibration_frames};eval_split={config.eval_split};roots={roots}"


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


class StepRunner:
    """A training step as the CPU options set it up: bf16 autocast where it is native (see
    :func:`transcg.cpu.resolve_precision`), NHWC input with ``channels_last``. The trainer and
    ``scripts/bench_dfnet.py --train`` both step through it."""

    def __init__(self, precision: str = "auto", channels_last: bool = True, device: str | torch.device = "cpu"):
        device = torch.device(device)
        self.precision = resolve_precision(precision, device)
        self.device_type = device.type
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format

    @classmethod
    def from_config(cls, config: TrainConfig, device: torch.device) -> "StepRunner":
        return cls(config.precision, config.channels_last, device)

    def prepare(self, model: torch.nn.Module) -> torch.nn.Module:
        """Move ``model``'s parameters to the chosen memory format (in place)."""
        return model.to(memory_format=self.memory_format)

    def forward(self, net, batch: dict):
        """Predicted depth (B, H, W) float32 metres; a variant network's parts dict
        (:class:`transcg.gated_dfnet.GatedHeightDFNet`, ``return_parts``), which the loss reads."""
        rgb = batch["rgb"].contiguous(memory_format=self.memory_format)
        with torch.autocast(self.device_type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            out = net(rgb, batch["depth"], **model_inputs(net, batch, parts=True))
        return out if isinstance(out, dict) else out.float()

    def step(self, net, batch: dict, loss_fn, optimizer) -> dict:
        """One optimiser step on ``batch``; returns the loss parts (floats)."""
        loss, parts = loss_fn(self.forward(net, batch), batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return parts


def model_inputs(net, batch: dict, parts: bool = False) -> dict:
    """The keyword inputs a variant network takes from a batch (intrinsics, the table plane,
    ``return_parts``); {} for DFNet."""
    model = net.module if isinstance(net, torch.nn.parallel.DistributedDataParallel) else net
    if not isinstance(model, GatedHeightDFNet):
        return {}
    kwargs = {"intrinsics": torch.stack([batch[k] for k in ("fx", "fy", "cx", "cy")], dim=1)}
    if "plane" in batch:
        kwargs["plane"] = (batch["plane"], batch["plane_ok"])
    return {**kwargs, "return_parts": True} if parts else kwargs


def _train_epoch(model, loader, loss_fn, optimizer, device, config, rank, epoch, step_hook, runner) -> dict:
    from tqdm import tqdm

    model.train()
    sums, steps = {}, 0
    total = len(loader) if config.max_steps_per_epoch is None else min(len(loader), config.max_steps_per_epoch)
    bar = tqdm(total=total, desc=f"epoch {epoch}", disable=not (config.progress and rank == 0), leave=False)
    for batch in loader:
        if steps >= total:
            break
        batch = _to_device(batch, device)
        parts = runner.step(model, batch, loss_fn, optimizer)
        steps += 1
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
        bar.update(1)
        bar.set_postfix(loss=f"{parts['loss']:.4g}")
        if step_hook is not None:
            step_hook(epoch, steps)
    bar.close()
    keys = sorted(sums)
    totals = torch.tensor([sums[k] for k in keys] + [steps], dtype=torch.float64, device=device)
    if dist.is_initialized():
        dist.all_reduce(totals)  # mean over all processes' steps
    totals = totals.cpu()
    means = {f"train_{k}": float(v) / max(float(totals[-1]), 1.0) for k, v in zip(keys, totals[:-1])}
    return {**means, "steps": steps}


@torch.no_grad()
def evaluate(model, dataset, device, batch_size: int = 8, rank: int = 0, world: int = 1, num_workers: int = 0) -> dict:
    """Table II metrics of ``model`` on ``dataset`` (mask = transparent ∩ valid gt), over all ranks."""
    model.eval()
    shard = Subset(dataset, list(range(rank, len(dataset), world)))
    acc = MetricAccumulator()
    for batch in DataLoader(shard, batch_size=batch_size, num_workers=num_workers):
        batch = _to_device(batch, device)
        pred = model(batch["rgb"], batch["depth"], **model_inputs(model, batch))
        acc.update(pred.float(), batch["depth_gt"], batch["initial_loss_mask"])
    if world > 1:
        packed = acc.merge_sums().to(device)
        dist.all_reduce(packed)
        acc.load_sums(packed.cpu())
    return acc.compute()



def _setup(config: TrainConfig):
    rank, world, local_rank = _distributed()
    device = _device(config, local_rank)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if config.batch_size % world:
        raise ValueError(f"batch_size {config.batch_size} must divide by the {world} processes")
    return rank, world, device


def train(config: TrainConfig, step_hook=None) -> dict:
    """Train (or resume training) DFNet as ``config`` says; returns the last epoch's log row.

    ``step_hook(epoch, step)`` is called after every optimiser step (tests use it to interrupt).
    """
    rank, world, device = _setup(config)
    if config.threads:
        torch.set_num_threads(config.threads)
    out_dir = Path(config.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    train_set, eval_set = _datasets(config)
    calibration = calibration_set(config)
    runner = StepRunner.from_config(config, device)
    model = runner.prepare(_initial_model(config).to(device))
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(config.milestones), config.gamma)
    start_epoch, best = 0, math.inf
    checkpoint = latest_checkpoint(out_dir) if config.resume else None
    if checkpoint is not None:
        state = load_checkpoint(checkpoint, model, optimizer, scheduler)  # optimizer state follows the params
        start_epoch, best = state["epoch"] + 1, state["extra"].get("best_rmse", math.inf)
        follow_config_schedule(optimizer, scheduler, config, start_epoch)
        # a best scored another way (more data, or a checkpoint older than the rule) is not comparable
        if state["extra"].get("best_rule") != _best_rule(config):
            best = math.inf
    net = model
    if world > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
    sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=config.seed)
    loader = DataLoader(train_set, batch_size=config.batch_size // world, sampler=sampler,
                        num_workers=config.num_workers, pin_memory=device.type == "cuda", drop_last=False)
    loss_fn = DFNetLoss(config.loss_config())
    rows = [r for r in read_log(out_dir) if r["epoch"] < start_epoch] if rank == 0 else []
    tb = _tensorboard(out_dir) if rank == 0 else None
    row = rows[-1] if rows else {}
    for epoch in range(start_epoch, config.epochs):
        row, best = _run_epoch(epoch, net, model, loader, sampler, train_set, eval_set, calibration, loss_fn,
                               optimizer, scheduler, device, config, rank, world, best, step_hook, runner)
        if rank == 0:
            rows.append(row)
            write_log(out_dir, rows)
            for k, v in row.items():
                if k != "epoch" and isinstance(v, (int, float)):
                    tb.add_scalar(k, v, epoch)
            tb.flush()
        if world > 1:
            dist.barrier()
    if tb is not None:
        tb.close()
    return row


def _initial_model(config: TrainConfig) -> torch.nn.Module:
    """DFNet built from ``config.model`` with ``config.init``, or loaded from ``config.init_weights``;
    the variant network when ``config.variant`` is set."""
    if config.variant is not None:
        return _initial_variant(config)
    if config.init_weights is None:
        return DFNet(**config.model, init=config.init)
    model = load_dfnet(config.init_weights).train()
    wanted = DFNet(**config.model)
    if model.config == wanted.config:
        return model
    if {**model.config, "residual": True} == wanted.config:
        # direct weights as the start of a residual DFNet: every layer kept, the last one zeroed
        wanted.load_state_dict(model.state_dict())
        wanted.zero_output()
        return wanted.train()
    raise ValueError(f"init_weights {config.init_weights} holds DFNet{model.config}, "
                     f"but TrainConfig.model is {config.model}")


def _initial_variant(config: TrainConfig) -> GatedHeightDFNet:
    """The variant of ``config.variant``: new, or its backbone from DFNet ``init_weights``, or those
    weights themselves when they are the same variant's (or differ only in ``backbone_input``)."""
    wanted = GatedHeightDFNet(config.variant_config())
    if config.init_weights is None:
        return wanted
    start = load_dfnet(config.init_weights)
    if isinstance(start, GatedHeightDFNet):
        # the same variant, or the same network reading another input (a height instead of the
        # depth): every layer is a start; with another input the first ones learn its range
        if _without_input(start.config) != _without_input(wanted.config):
            raise ValueError(f"init_weights {config.init_weights} holds GatedHeightDFNet{start.config}, "
                             f"but TrainConfig.variant gives {wanted.config}")
        wanted.load_state_dict(start.state_dict())
        return wanted.train()
    wanted.load_backbone(start)
    return wanted.train()


def _without_input(variant_config: dict) -> dict:
    return {k: v for k, v in variant_config.items() if k != "backbone_input"}


def follow_config_schedule(optimizer, scheduler, config: TrainConfig, epoch: int) -> None:
    """Make a resumed run's learning rate follow ``config`` (lr, milestones, gamma), not the schedule
    saved in its checkpoint, from ``epoch`` (0-based, the next to train) on.

    A loaded ``MultiStepLR`` keeps the milestones it was built with, so a config that moves a
    milestone would otherwise be ignored without a word; a milestone moved into the past applies at
    once. The learning rate of epoch ``epoch`` is ``lr * gamma ** (milestones <= epoch)``.
    """
    milestones = sorted(config.milestones)
    lr = config.lr * config.gamma ** bisect.bisect_right(milestones, epoch)
    scheduler.milestones = Counter(milestones)
    scheduler.gamma = config.gamma
    scheduler.base_lrs = [config.lr] * len(optimizer.param_groups)
    for group in optimizer.param_groups:
        group["initial_lr"], group["lr"] = config.lr, lr
    scheduler._last_lr = [lr] * len(optimizer.param_groups)


def _run_epoch(epoch, net, model, loader, sampler, train_set, eval_set, calibration, loss_fn, optimizer,
               scheduler, device, config, rank, world, best, step_hook, runner):
    sampler.set_epoch(epoch)
    train_set.set_epoch(epoch)
    start = time.perf_counter()
    lr = optimizer.param_groups[0]["lr"]
    losses = _train_epoch(net, loader, loss_fn, optimizer, device, config, rank, epoch, step_hook, runner)
    row = {"epoch": epoch, "lr": lr, **losses}
    scheduler.step()
    scored = eval_set is not None and (epoch + 1) % config.eval_every == 0
    if calibration is not None and (scored or epoch == config.epochs - 1):
        # every rank averages the same frames, so the statistics stay identical across ranks
        row["bn_frames"] = recalibrate(model, calibration, device, max(config.batch_size // world, 1))
    if scored:
        metrics = evaluate(model, eval_set, device, config.batch_size // world, rank, world, config.num_workers)
        row.update({f"eval_{k}": v for k, v in metrics.items()})
    row["time_s"] = time.perf_counter() - start
    rmse = row.get("eval_rmse", math.nan)
    improved = not math.isnan(rmse) and rmse < best
    best = rmse if improved else best
    if rank == 0:
        meta = {"epoch": epoch, "train_config": config.to_dict(), "metrics": row}
        save_weights(model, Path(config.out_dir) / "last.safetensors", metadata=meta)
        if improved or math.isinf(best):  # until an epoch is scored, the best is the last
            save_weights(model, Path(config.out_dir) / "best.safetensors", metadata=meta)
        extra = {"best_rmse": best, "best_rule": _best_rule(config),
                 "config": json.dumps(config.to_dict())}
        save_checkpoint(config.out_dir, epoch, model, optimizer, scheduler, extra=extra)
    return row, best


def _tensorboard(out_dir: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(out_dir / "tb"))
