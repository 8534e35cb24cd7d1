"""Depth metrics against hand-computed values (docs/architecture.md#metrics definitions)."""

import math

import numpy as np
import pytest
import torch

from transcg.metrics import (METRIC_NAMES, HeightBandErrors, MetricAccumulator, TiltBandErrors, compute_metrics,
                             per_image_metrics)

GT = np.array([[1.0, 2.0], [0.5, 0.0]])
PRED = np.array([[1.08, 1.8], [0.0, 1.0]])  # last pixel: gt 0 -> never evaluated


def test_single_image_hand_computed():
    m = compute_metrics(PRED, GT, np.ones_like(GT, dtype=bool))
    assert m["num_images"] == 1
    assert m["rmse"] == pytest.approx(math.sqrt((0.08**2 + 0.2**2 + 0.5**2) / 3))
    assert m["mae"] == pytest.approx((0.08 + 0.2 + 0.5) / 3)
    assert m["rel"] == pytest.approx((0.08 / 1.0 + 0.2 / 2.0 + 0.5 / 0.5) / 3)
    assert m["delta_1.05"] == pytest.approx(0.0)
    assert m["delta_1.10"] == pytest.approx(100 / 3)   # only 1.08
    assert m["delta_1.25"] == pytest.approx(200 / 3)   # 1.08 and 2/1.8; the 0 prediction fails


def test_mask_restricts_pixels():
    mask = np.array([[True, False], [False, False]])
    m = compute_metrics(PRED, GT, mask)
    assert m["rmse"] == pytest.approx(0.08)
    assert m["delta_1.10"] == pytest.approx(100.0)


def test_per_image_average_and_empty_images_skipped():
    pred = np.stack([PRED, PRED, GT])
    gt = np.stack([GT, GT, GT])
    mask = np.ones_like(gt, dtype=bool)
    mask[1] = False  # empty mask: skipped, not counted as zero
    acc = MetricAccumulator()
    acc.update(pred[:2], gt[:2], mask[:2])
    acc.update(torch.from_numpy(pred[2:]), torch.from_numpy(gt[2:]), torch.from_numpy(mask[2:]))
    m = acc.compute()
    assert m["num_images"] == 2 and m["num_skipped"] == 1
    single = compute_metrics(PRED, GT, np.ones_like(GT, dtype=bool))
    for name in ("rmse", "mae", "rel"):
        assert m[name] == pytest.approx(single[name] / 2)
    assert m["delta_1.25"] == pytest.approx((200 / 3 + 100) / 2)


def test_negative_prediction_is_failure():
    gt = np.array([[1.0]])
    m = compute_metrics(np.array([[-1.0]]), gt, np.ones((1, 1), bool))
    assert m["delta_1.25"] == 0.0
    assert m["mae"] == pytest.approx(2.0)


def test_all_empty_gives_nan_and_shapes_checked():
    m = compute_metrics(PRED, GT, np.zeros_like(GT, dtype=bool))
    assert m["num_images"] == 0 and all(math.isnan(m[n]) for n in METRIC_NAMES)
    with pytest.raises(ValueError, match="must match"):
        per_image_metrics(PRED, GT[:1], np.ones_like(GT, dtype=bool))


def test_phantom_counts_split_the_image_into_glass_ring_and_the_rest():
    from transcg.phantoms import phantom_counts

    gt = np.full((40, 60), 0.7)
    mask = np.zeros((40, 60), bool)
    mask[10:20, 20:30] = True  # 100 glass pixels
    depth = gt.copy()
    depth[10:15, 20:30] = 0.65  # half the glass 5 cm in front: phantoms
    depth[15:20, 20:30] = 0.68  # the other half 2 cm in front: within the margin
    depth[10:20, 31] = 0.6  # a column 2 px right of the glass, in the 8 px ring
    depth[35:40, 0:4] = 0.5  # a far corner
    depth[0, 0] = 0.0  # a hole is never a phantom
    counts = phantom_counts(depth, gt, mask)
    # the ring: every pixel within 8 steps (4-connected) of the square, 100 + 2·8·20 + 2·8·7 = 532, less the square
    assert counts["glass"] == (50, 100)
    assert counts["ring"] == (10, 432)
    assert counts["elsewhere"] == (20, 40 * 60 - 532)
    # pixels without a true depth, or outside ``valid``, are not counted
    gt_holes = gt.copy()
    gt_holes[10:15, 20:30] = 0.0
    assert phantom_counts(depth, gt_holes, mask)["glass"] == (0, 50)
    valid = np.ones_like(mask)
    valid[35:40, 0:4] = False
    assert phantom_counts(depth, gt, mask, valid)["elsewhere"][0] == 0
    with pytest.raises(ValueError, match="one size"):
        phantom_counts(depth, gt[:, :50], mask)


def test_height_bands_pool_signed_errors_by_the_truths_height():
    height = np.array([[0.01, 0.02, -0.001, 0.12], [0.25, 0.25, 0.05, 0.9]])
    gt = np.full(height.shape, 0.7)
    pred = gt + np.array([[0.01, -0.01, 0.0, 0.05], [0.10, 0.12, 0.0, 1.0]])
    mask = np.ones(height.shape, bool)
    mask[1, 3] = False  # off the glass: never counted
    bands = HeightBandErrors(edges_m=(0.0, 0.03, 0.1, 0.2, float("inf")), far_m=0.03)
    bands.update(torch.from_numpy(pred), gt, mask, height)
    foot, lower, body, top = bands.compute()
    assert foot["pixels"] == 3  # the point a millimetre under the plane counts in the first band
    assert foot["rmse"] == pytest.approx(np.sqrt(2e-4 / 3)) and foot["median_error"] == pytest.approx(0.0)
    assert lower["pixels"] == 1 and body["pixels"] == 1 and body["share_behind"] == 1.0
    assert top["pixels"] == 2 and top["median_error"] == pytest.approx(0.11) and top["share"] == pytest.approx(2 / 7)
    assert HeightBandErrors().compute()[0]["pixels"] == 0
    with pytest.raises(ValueError, match="must match"):
        bands.update(pred, gt, mask[:1], height)
    with pytest.raises(ValueError, match="increasing"):
        HeightBandErrors(edges_m=(0.1, 0.0))


def test_tilt_bands_average_each_images_glass_rmse_by_its_cameras_tilt():
    gt = np.full((2, 3), 0.7)
    mask = np.array([[True, True, False], [False, False, False]])
    tilts = TiltBandErrors(edges_deg=(0.0, 20.0, 45.0, 90.0))
    tilts.update(gt + 0.03, gt, mask, 5.0)           # RMSE 0.03, from above
    tilts.update(gt + np.array([[0.01, -0.01, 9.0], [9.0, 9.0, 9.0]]), gt, mask, 12.0)  # 0.01: off-glass errors ignored
    tilts.update(gt + 0.2, gt, mask, 70.0)           # from the side
    tilts.update(gt + 0.5, gt, mask, 90.0)           # the last edge belongs to the last band
    tilts.update(gt + 1.0, gt, np.zeros_like(mask), 30.0)  # no glass: left out
    tilts.update(gt + 1.0, gt, mask, float("nan"))   # no plane: left out
    above, middle, side = tilts.compute()
    assert above["frames"] == 2 and above["rmse"] == pytest.approx(0.02)
    assert middle["frames"] == 0 and np.isnan(middle["rmse"])
    assert side["frames"] == 2 and side["rmse"] == pytest.approx(0.35)
    with pytest.raises(ValueError, match="one \\(H, W\\) image"):
        tilts.update(gt[None], gt[None], mask[None], 10.0)
    with pytest.raises(ValueError, match="increasing"):
        TiltBandErrors(edges_deg=(0.0, 0.0))
