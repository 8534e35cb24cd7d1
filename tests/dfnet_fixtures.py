"""A small DFNet for the fast-path tests: BatchNorms with non-trivial statistics and affine terms,
so that folding them into the convolutions matters."""

from __future__ import annotations

import torch

from transcg.model import DFNet


def dfnet_with_batchnorm_statistics(rgb: torch.Tensor, depth: torch.Tensor, **config) -> DFNet:
    """DFNet(**config) seeded with 0, BatchNorm weights in [0.5, 1.5] and biases ~ N(0, 0.1), its
    running statistics set by one training-mode forward on ``rgb`` (B,3,H,W) and ``depth`` (B,H,W)
    metres; returned in eval mode."""
    torch.manual_seed(0)
    net = DFNet(**config)
    for bn in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        torch.nn.init.uniform_(bn.weight, 0.5, 1.5)
        torch.nn.init.normal_(bn.bias, 0.0, 0.1)
    net.train()
    with torch.no_grad():
        net(rgb, depth)
    return net.eval()
