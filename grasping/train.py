"""Resumable training of the grasp detector on cached view samples (``grasping.label_cache``).

State lives in ``out_dir``: ``model.safetensors`` (weights + config), ``trainer.pt`` (optimizer,
scheduler, step; read with ``weights_only=True``) and ``log.csv`` (one row per logged step).
Rerunning with the same ``out_dir`` continues from the last checkpoint.
"""

from __future__ import annotations

import csv
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from grasping.label_cache import GraspTrainingSet, collate
from grasping.detector import DetectorConfig, GraspDetector, GraspNetBaseline
from grasping.grasp_loss import grasp_loss, seed_targets, training_views
from transcg.io import atomic_path

LOG_FIELDS = ("step", "seconds", "lr", "total", "objectness", "view", "score", "angle", "width", "tolerance")


@dataclass(frozen=True)
class DetectorTrainConfig:
    """Optimisation settings. The learning rate drops ×0.1 at each fraction in ``decay_at``."""

    steps: int = 6000
    batch_size: int = 2
    lr: float = 1e-3
    weight_decay: float = 1e-4
    decay_at: tuple = (0.6, 0.85)
    teacher: float = 0.5
    log_every: int = 10
    checkpoint_every: int = 100
    seed: int = 0
    #: torch device of the network and batches ("cpu", "cuda", "cuda:1"); the CPU is the tested path.
    device: str = "cpu"

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError(f"DetectorTrainConfig needs steps >= 1, batch_size >= 1, lr > 0; got {self}")
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError):
            raise ValueError(f"DetectorTrainConfig.device must be a torch device such as 'cpu' or 'cuda', "
                             f"got {self.device!r}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"DetectorTrainConfig.device={self.device!r}, but torch sees no CUDA device here")
        if not 0 <= self.teacher <= 1:
            raise ValueError(f"DetectorTrainConfig.teacher must be in [0, 1], got {self.teacher}")


def train_step(model: GraspNetBaseline, batch: dict, optimizer, teacher: float, generator=None) -> dict:
    """One optimisation step on a collated batch; returns the loss terms (floats)."""
    model.train()
    enc = model.encode(batch["points"])
    targets = seed_targets(batch, enc["seed_index"], model.cfg.num_angles)
    out = model.heads(enc, training_views(enc, targets, teacher, generator))
    loss, terms = grasp_loss(out, targets)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
    optimizer.step()
    return terms


def _batches(dataset, batch_size: int, seed: int, start_step: int):
    """Endless shuffled batches, deterministic in (seed, epoch); skips to ``start_step``."""
    per_epoch = max(1, len(dataset) // batch_size)
    step = start_step
    while True:
        epoch, offset = divmod(step, per_epoch)
        order = np.random.default_rng([seed, epoch]).permutation(len(dataset))
        for b in range(offset, per_epoch):
            yield collate([dataset[int(i)] for i in order[b * batch_size:(b + 1) * batch_size]])
        step = (epoch + 1) * per_epoch


def _scheduler(optimizer, config: DetectorTrainConfig):
    milestones = [int(f * config.steps) for f in config.decay_at]
    return torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones, gamma=0.1)


def train_detector(data_root: str | os.PathLike, out_dir: str | os.PathLike, detector_config: DetectorConfig = DetectorConfig(),
                   config: DetectorTrainConfig = DetectorTrainConfig(), progress: bool = True) -> GraspDetector:
    """Train (or resume) and return the detector; see the module docstring for the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    weights, state_path = out / "model.safetensors", out / "trainer.pt"
    device = torch.device(config.device)
    detector = GraspDetector.load(weights, device=device) if weights.is_file() else \
        GraspDetector(GraspNetBaseline(detector_config), device=device)
    model = detector.model
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = _scheduler(optimizer, config)
    step = 0
    if state_path.is_file() and weights.is_file():
        state = torch.load(state_path, weights_only=True, map_location=device)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step = int(state["step"])
    dataset = GraspTrainingSet(data_root, num_angles=model.cfg.num_angles)
    generator = torch.Generator(device=device).manual_seed(config.seed + step)
    bar = _progress(progress, config.steps, step)
    t0 = time.perf_counter()
    for batch in _batches(dataset, config.batch_size, config.seed, step):
        if step >= config.steps:
            break
        batch = {k: v.to(device) for k, v in batch.items()}
        terms = train_step(model, batch, optimizer, config.teacher, generator)
        scheduler.step()
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{terms['total']:.3f}")
        if step % config.log_every == 0 or step == config.steps:
            _log(out / "log.csv", step, time.perf_counter() - t0, optimizer.param_groups[0]["lr"], terms)
        if step % config.checkpoint_every == 0 or step == config.steps:
            _checkpoint(detector, optimizer, scheduler, step, weights, state_path)
    bar.close()
    detector.refresh()
    return detector


def _checkpoint(detector, optimizer, scheduler, step, weights, state_path) -> None:
    detector.save(weights)
    with atomic_path(state_path) as tmp:
        torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "step": step}, tmp)


def _log(path: Path, step: int, seconds: float, lr: float, terms: dict) -> None:
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        if new:
            w.writeheader()
        w.writerow({"step": step, "seconds": round(seconds, 2), "lr": lr, **{k: round(terms[k], 5) for k in LOG_FIELDS[3:]}})


def _progress(enabled: bool, total: int, initial: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc="train", unit="step")
