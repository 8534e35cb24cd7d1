"""Precise BatchNorm statistics: running means and variances recomputed on full-size frames.

CPU training here steps on small crops, most of them centred on the glass
(``TrainConfig.crop_size``, ``mask_crop_prob``), so BatchNorm's running statistics (an exponential
average with momentum 0.1 over the last few crop batches) describe crops, not the full frames that
inference sees, and they swing from epoch to epoch. In the standing run at epoch 81 the gate of
:class:`transcg.gated_dfnet.GatedHeightDFNet` opened on 44–95 % of the off-glass pixels with its
running statistics and on 3–10 % with the same frames' batch statistics; recomputed over 33 full
training frames, the off-glass pixels worse than raw fell from 74–100 % to 5–15 %
(docs/dfnet.md#precise-batchnorm-statistics).

:func:`recalibrate_batchnorm` is "precise BN" (Wu & Johnson, "Rethinking 'Batch' in BatchNorm",
2021): a cumulative average over a fixed set of frames, in train mode and without gradients; no
parameter changes. ``transcg.train`` runs it before every evaluation; ``scripts/recalibrate_bn.py``
applies it to weights already written.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from torch import nn


def batchnorm_layers(model: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    """Every BatchNorm layer of ``model`` (1d/2d/3d and SyncBatchNorm)."""
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


@torch.no_grad()
def recalibrate_batchnorm(model: nn.Module, batches: Iterable[dict],
                          forward: Callable[[nn.Module, dict], object]) -> int:
    """Replace every BatchNorm layer's running mean and variance by their average over ``batches``.

    Args:
        model: a network with BatchNorm layers that track running statistics.
        batches: batch dicts as a DataLoader yields them (full-size frames, the inference input).
        forward: ``forward(model, batch)`` runs the network on one batch (its output is discarded).
    Returns:
        The number of frames averaged over (the batches' first dimension, summed).
    Raises:
        ValueError: ``model`` has no BatchNorm layer tracking statistics, or ``batches`` is empty
            (the statistics are then left as they were, as they are when ``forward`` raises).

    The model is left in eval mode with each layer's momentum restored; its parameters and
    ``num_batches_tracked`` semantics are torch's.
    """
    layers = [m for m in batchnorm_layers(model) if m.track_running_stats]
    if not layers:
        raise ValueError(f"{type(model).__name__} has no BatchNorm layer tracking running statistics")
    saved = [(m.momentum, m.running_mean.clone(), m.running_var.clone(), m.num_batches_tracked.clone())
             for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # None: a cumulative (equal-weight) average over every batch
    was_training = model.training
    model.train()
    frames, done = 0, False
    try:
        for batch in batches:
            forward(model, batch)
            frames += len(next(iter(batch.values())))
        done = frames > 0
    finally:
        for m, (momentum, mean, var, tracked) in zip(layers, saved):
            m.momentum = momentum
            if not done:  # an error or no frames: the statistics as they were, not half an average
                m.running_mean.copy_(mean), m.running_var.copy_(var), m.num_batches_tracked.copy_(tracked)
        model.train(was_training)
    if not done:
        raise ValueError("recalibrate_batchnorm: no batches to average over")
    model.eval()
    return frames
