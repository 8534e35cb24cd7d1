"""Precise BatchNorm statistics (transcg.batchnorm): known averages, error paths, nothing half-written."""

import pytest
import torch
from torch import nn

from transcg.batchnorm import batchnorm_layers, recalibrate_batchnorm


def _forward(model, batch):
    return model(batch["x"])


def _batches(*means):
    """(4, 3, 5, 5) batches of N(mean, 1) per batch, seeded."""
    g = torch.Generator().manual_seed(0)
    return [{"x": mean + torch.randn(4, 3, 5, 5, generator=g)} for mean in means]


def test_statistics_are_the_equal_weight_average_of_every_batch():
    model = nn.Sequential(nn.Conv2d(3, 3, 1), nn.BatchNorm2d(3))
    model[0].weight.data = torch.eye(3)[:, :, None, None]
    model[0].bias.data.zero_()  # the identity: the BatchNorm sees the batches themselves
    model[1].momentum = 0.1
    model[1].running_mean.fill_(100.0)  # stale statistics that must not leak into the average
    batches = _batches(0.0, 2.0, 10.0)
    frames = recalibrate_batchnorm(model, batches, _forward)
    means = torch.stack([b["x"].mean(dim=(0, 2, 3)) for b in batches])
    variances = torch.stack([b["x"].transpose(0, 1).reshape(3, -1).var(dim=1) for b in batches])  # unbiased
    torch.testing.assert_close(model[1].running_mean, means.mean(0), atol=1e-5, rtol=0)
    torch.testing.assert_close(model[1].running_var, variances.mean(0), atol=1e-5, rtol=0)
    assert frames == 12 and model[1].momentum == 0.1 and not model.training
    assert model[1].running_mean.mean() == pytest.approx(4.0, abs=0.3)  # (0 + 2 + 10) / 3, not the last batch's


def test_the_result_does_not_depend_on_the_statistics_before():
    a, b = nn.BatchNorm2d(3), nn.BatchNorm2d(3)
    b.running_mean.fill_(-7.0), b.running_var.fill_(50.0)
    for m in (a, b):
        recalibrate_batchnorm(m, _batches(1.0, 3.0), _forward)
    torch.testing.assert_close(a.running_mean, b.running_mean)
    torch.testing.assert_close(a.running_var, b.running_var)


def test_a_model_without_batchnorm_or_without_batches_is_an_error_and_changes_nothing():
    with pytest.raises(ValueError, match="no BatchNorm"):
        recalibrate_batchnorm(nn.Conv2d(3, 3, 1), _batches(0.0), _forward)
    bn = nn.BatchNorm2d(3)
    bn.running_mean.fill_(5.0)
    bn.train()
    with pytest.raises(ValueError, match="no batches"):
        recalibrate_batchnorm(bn, [], _forward)
    assert torch.all(bn.running_mean == 5.0) and bn.momentum == 0.1 and bn.training


def test_a_forward_that_fails_halfway_leaves_the_statistics_as_they_were():
    bn = nn.BatchNorm2d(3).eval()
    bn.running_mean.fill_(5.0)
    seen = []

    def failing(model, batch):
        if seen:
            raise RuntimeError("out of memory")
        seen.append(model(batch["x"]))

    with pytest.raises(RuntimeError, match="out of memory"):
        recalibrate_batchnorm(bn, _batches(0.0, 1.0), failing)
    assert torch.all(bn.running_mean == 5.0) and bn.num_batches_tracked == 0
    assert bn.momentum == 0.1 and not bn.training


def test_batchnorm_layers_finds_every_kind():
    model = nn.Sequential(nn.BatchNorm1d(2), nn.Sequential(nn.BatchNorm2d(3)), nn.ReLU())
    assert [type(m) for m in batchnorm_layers(model)] == [nn.BatchNorm1d, nn.BatchNorm2d]
