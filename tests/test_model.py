"""DFNet architecture, weights I/O, fast inference paths, surface normals and the loss."""

import warnings

import numpy as np
import pytest
import torch

from conftest import requires_bf16
from transcg.fast_inference import build_inference_model, fold_batchnorm
from transcg.loss import DFNetLoss, LossConfig, depth_loss, height_gradient_loss
from transcg.io import WeightsFileError
from transcg.model import DFNet, count_parameters, fill_missing_depth
from transcg.weights_io import load_dfnet, save_weights, weights_config_path
from transcg.normals import normal_valid_mask, normals_from_depth, normals_from_depth_np


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _inputs(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), 0.5 + torch.rand(b, h, w, generator=g)


def test_parameter_count_matches_official():
    assert count_parameters(DFNet()) == 1_251_197


def test_batchnorm_eps_is_default():
    eps = {m.eps for m in DFNet().modules() if isinstance(m, torch.nn.BatchNorm2d)}
    assert eps == {1e-5}


@pytest.mark.parametrize("h,w", [(48, 64), (50, 70), (17, 33)])
def test_output_shape_any_size(h, w):
    model = DFNet().eval()
    rgb, depth = _inputs(2, h, w)
    with torch.no_grad():
        out = model(rgb, depth)
        out4 = model(rgb, depth[:, None])
    assert out.shape == (2, h, w) and out.dtype == torch.float32
    torch.testing.assert_close(out, out4)


@pytest.mark.parametrize("h,w", [(48, 64), (37, 53)])
def test_untrained_residual_dfnet_returns_the_input_depth(h, w):
    torch.manual_seed(0)
    net = DFNet(hidden=16, num_layers=2, growth=4, residual=True).eval()
    depth = torch.rand(2, h, w) + 0.4
    depth[:, :5] = 0.0  # missing rows: filled from the valid ones below
    with torch.no_grad():
        out = net(torch.rand(2, 3, h, w), depth)
    valid = depth > 0
    torch.testing.assert_close(out[valid], depth[valid], atol=0, rtol=0)
    assert (out[~valid] >= 0.4).all() and (out[~valid] <= 1.4).all()
    assert net.config["residual"] and "residual" not in DFNet(hidden=16, num_layers=2, growth=4).config


def test_fill_missing_depth_keeps_valid_pixels_and_fills_holes_from_their_surroundings():
    depth = torch.zeros(1, 1, 32, 48)
    depth[..., 3, 5] = 0.8
    torch.testing.assert_close(fill_missing_depth(depth), torch.full_like(depth, 0.8))  # one valid pixel
    depth = torch.full((1, 1, 32, 48), 0.6)
    depth[..., :, 24:] = 1.2
    depth[..., 10:20, 4:12] = 0.0   # a hole inside the 0.6 m half
    depth[..., 10:20, 36:44] = 0.0  # and one inside the 1.2 m half
    filled = fill_missing_depth(depth)
    assert torch.equal(filled[depth > 0], depth[depth > 0])
    torch.testing.assert_close(filled[..., 10:20, 4:12], torch.full((1, 1, 10, 8), 0.6))
    torch.testing.assert_close(filled[..., 10:20, 36:44], torch.full((1, 1, 10, 8), 1.2))
    assert torch.equal(fill_missing_depth(torch.zeros(2, 1, 16, 16)), torch.zeros(2, 1, 16, 16))


def _paths_here():
    from transcg.cpu import cpu_features

    f = cpu_features()
    return ["fp32"] + (["bf16"] if f.bf16_native else []) + (["winograd"] if f.nnpack else []) + \
        (["int8"] if f.int8 else [])


@pytest.mark.parametrize("precision", _paths_here())
def test_every_inference_path_adds_the_input_depth_of_a_residual_dfnet(precision, tmp_path):
    torch.manual_seed(1)
    net = DFNet(hidden=16, num_layers=2, growth=4, residual=True).eval()
    torch.nn.init.normal_(net.head[-1].weight, std=0.2)  # a correction of a few cm, as after training
    save_weights(net, tmp_path / "r.safetensors")
    net = load_dfnet(tmp_path / "r.safetensors")
    assert net.residual
    rgb, depth = torch.rand(1, 3, 37, 53), torch.rand(1, 37, 53) + 0.5
    depth[:, 30:, 40:] = 0.0  # a hole at the padded corner: filled the same way on every path
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # int8 without a calibration file warns that it calibrates now
        ref = net(rgb, depth)
        out = build_inference_model(net, precision)(rgb, depth)
    # bf16/int8 round the correction, never the sensor depth it is added to (bf16 would: 4-8 mm)
    tolerance = {"fp32": 1e-5, "winograd": 1e-4, "bf16": 1e-3, "int8": 2e-3}[precision]
    assert (out - ref).abs().max() < tolerance
    assert (ref - depth).abs().max() > 10 * tolerance  # the correction is not negligible


def test_depth_is_used():
    model = DFNet().eval()
    rgb, depth = _inputs(1, 48, 64)
    with torch.no_grad():
        assert not torch.allclose(model(rgb, depth), model(rgb, depth * 0.5))


def test_bad_shapes_rejected():
    model = DFNet()
    with pytest.raises(ValueError, match="rgb"):
        model(torch.rand(1, 4, 32, 32), torch.rand(1, 32, 32))
    with pytest.raises(ValueError, match="differ"):
        model(torch.rand(1, 3, 32, 32), torch.rand(1, 32, 48))


def test_weights_round_trip(tmp_path):
    torch.manual_seed(0)
    model = DFNet(hidden=16, num_layers=2, growth=4).eval()
    path = tmp_path / "w.safetensors"
    save_weights(model, path, metadata={"epoch": 3})
    loaded = load_dfnet(path)
    rgb, depth = _inputs(1, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(loaded(rgb, depth), model(rgb, depth))
    assert (tmp_path / "w.json").is_file()
    with pytest.raises(FileNotFoundError):
        load_dfnet(tmp_path / "missing.safetensors")


def _residual_model():
    torch.manual_seed(0)
    model = DFNet(hidden=16, num_layers=2, growth=4, residual=True).eval()
    with torch.no_grad():
        model.head[-1].weight.normal_(0, 0.01)  # a trained correction, not the zero start
    return model


def test_weights_carry_their_config_without_the_json(tmp_path):
    """A residual network's weights fit a direct one's shapes: read without their JSON as a direct
    network they would return the correction (centimetres) for the depth (~0.7 m)."""
    model = _residual_model()
    path = tmp_path / "w.safetensors"
    save_weights(model, path)
    weights_config_path(path).unlink()
    loaded = load_dfnet(path)
    assert loaded.config == model.config
    rgb, depth = _inputs(1, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(loaded(rgb, depth), model(rgb, depth))


def test_a_json_of_other_weights_is_refused(tmp_path):
    save_weights(_residual_model(), tmp_path / "res.safetensors")
    save_weights(DFNet(hidden=16, num_layers=2, growth=4), tmp_path / "direct.safetensors")
    (tmp_path / "direct.json").replace(tmp_path / "res.json")
    with pytest.raises(WeightsFileError, match="other weights"):
        load_dfnet(tmp_path / "res.safetensors")


def test_weights_without_a_header_config_read_their_json(tmp_path):
    """Files saved before the header held the config (the runs of earlier sessions) still load."""
    from safetensors.torch import save_file

    model = _residual_model()
    path = tmp_path / "old.safetensors"
    save_weights(model, path)
    save_file(model.state_dict(), str(path), metadata={"format": "pt", "model": "DFNet"})
    assert load_dfnet(path).config == model.config


def _model_with_stats(rgb, depth):
    torch.manual_seed(0)
    model = DFNet()
    model.train()
    with torch.no_grad():
        model(rgb, depth)  # populate BatchNorm running stats
    return model.eval()


def _check_fp32_fast_path(model, rgb, depth):
    with torch.inference_mode():
        ref = model(rgb, depth)
        torch.testing.assert_close(fold_batchnorm(model)(rgb, depth), ref, atol=1e-4, rtol=1e-4)
        fused = build_inference_model(model, "fp32")  # fused conv+ReLU, reordered DUC, NHWC
        torch.testing.assert_close(fused(rgb, depth), ref, atol=1e-4, rtol=1e-4)
        odd = _inputs(1, 37, 50, seed=3)
        torch.testing.assert_close(fused(*odd), model(*odd), atol=1e-4, rtol=1e-4)


def test_fold_batchnorm_and_fused_fp32_match_eager():
    rgb, depth = _inputs(2, 48, 64)
    _check_fp32_fast_path(_model_with_stats(rgb, depth), rgb, depth)


def test_fp32_fast_path_without_onednn_fused_ops_matches_eager(without_fast_cpu_paths):
    """On a CPU without oneDNN's fused ops the same modules run plain conv + ReLU: same output."""
    rgb, depth = _inputs(2, 48, 64)
    model = _model_with_stats(rgb, depth)
    assert build_inference_model(model, "auto").dtype == torch.float32
    _check_fp32_fast_path(model, rgb, depth)


@requires_bf16
def test_bf16_fast_path_close_to_fp32():
    rgb, depth = _inputs(2, 48, 64)
    model = _model_with_stats(rgb, depth)
    with torch.inference_mode():
        ref = model(rgb, depth)
        bf16 = build_inference_model(model, "bf16")(rgb, depth)
    assert bf16.dtype == torch.float32
    assert (bf16 - ref).abs().max() < 0.05 * ref.abs().max() + 1e-3


def test_normals_of_tilted_plane():
    # plane z = 1 + a·x (camera frame): normal ∝ (a, 0, -1), oriented towards the camera
    a, fx, cx, cy = 0.5, 100.0, 40.0, 30.0
    u, v = np.meshgrid(np.arange(80), np.arange(60))
    z = 1.0 / (1.0 - a * (u - cx) / fx)
    K = np.array([[fx, 0, cx], [0, fx, cy], [0, 0, 1.0]])
    n = normals_from_depth_np(z, K)
    expected = np.array([a, 0.0, -1.0]) / np.hypot(a, 1.0)
    np.testing.assert_allclose(n[5:-5, 5:-5], np.broadcast_to(expected, n[5:-5, 5:-5].shape), atol=1e-4)


def test_normals_undefined_at_holes():
    depth = torch.ones(1, 6, 8)
    depth[0, 2, 3] = 0
    valid = normal_valid_mask(depth)
    assert not valid[0, 2, 3] and not valid[0, 2, 2] and not valid[0, 1, 3] and valid[0, 4, 4]
    n = normals_from_depth(depth, 100.0, 100.0, 4.0, 3.0)
    assert torch.all(n[0, :, 2, 3] == 0)


def _batch(b=2, h=32, w=48, seed=0):
    rgb, gt = _inputs(b, h, w, seed)
    mask = torch.ones(b, h, w, dtype=torch.bool)
    f = torch.full((b,), 40.0)
    return {"rgb": rgb, "depth": gt * (torch.rand(b, h, w) > 0.3), "depth_gt": gt, "loss_mask": mask,
            "fx": f, "fy": f, "cx": torch.full((b,), w / 2), "cy": torch.full((b,), h / 2)}


def test_loss_values():
    batch = _batch()
    loss = DFNetLoss(LossConfig(beta=0.001))
    total, parts = loss(batch["depth_gt"].clone(), batch)
    assert parts["loss"] == pytest.approx(0.0, abs=1e-6)
    total, parts = loss(batch["depth_gt"] + 0.1, batch)
    assert parts["loss_depth"] == pytest.approx(0.01, rel=1e-4)
    mask = batch["loss_mask"].clone()
    mask[0] = False  # an empty image is skipped, not averaged in as zero
    assert depth_loss(batch["depth_gt"] + 0.1, batch["depth_gt"], mask).item() == pytest.approx(0.01, rel=1e-4)
    with pytest.raises(ValueError, match="beta"):
        LossConfig(beta=-1.0)


def test_l1_depth_loss_takes_the_median_where_mse_takes_the_mean():
    batch = _batch()
    l1, mse = DFNetLoss(LossConfig(beta=0.0, depth_norm="l1")), DFNetLoss(LossConfig(beta=0.0))
    assert l1(batch["depth_gt"] - 0.1, batch)[1]["loss_depth"] == pytest.approx(0.1, rel=1e-4)
    # a quarter of the pixels 0.4 m too far (the sensor through glass): the best constant shift
    # is 0 under L1 (the median) and 0.1 m under MSE (the mean)
    truth = batch["depth_gt"]
    far = truth.clone()
    far[:, : far.shape[1] // 4] += 0.4
    batch = dict(batch, depth_gt=far)
    shifts = torch.linspace(-0.05, 0.2, 26)
    best = {name: shifts[int(torch.stack([fn(truth + s, batch)[0] for s in shifts]).argmin())].item()
            for name, fn in (("l1", l1), ("mse", mse))}
    assert best["l1"] == pytest.approx(0.0, abs=0.011) and best["mse"] == pytest.approx(0.1, abs=0.011)
    with pytest.raises(ValueError, match="depth_norm"):
        LossConfig(depth_norm="l3")


def test_huber_depth_loss_is_the_mse_below_delta_and_linear_beyond():
    """δ = 5 cm: a 2 cm error costs 0.02² m² as under MSE; a 1 m error (a floor pixel placed on the
    table) costs 2·0.05·1 − 0.05² = 0.0975 m², not 1 m², so its gradient is bounded by 2δ."""
    batch = _batch()
    huber = DFNetLoss(LossConfig(beta=0.0, depth_norm="huber", huber_delta=0.05))
    truth = batch["depth_gt"]
    assert huber(truth + 0.02, batch)[1]["loss_depth"] == pytest.approx(0.0004, rel=1e-4)
    assert huber(truth - 1.0, batch)[1]["loss_depth"] == pytest.approx(0.0975, rel=1e-4)
    pred = (truth + 1.0).requires_grad_()
    huber(pred, batch)[0].backward()
    mse_pred = (truth + 1.0).requires_grad_()
    DFNetLoss(LossConfig(beta=0.0))(mse_pred, batch)[0].backward()
    assert pred.grad.abs().max().item() == pytest.approx(0.05 * mse_pred.grad.abs().max().item(), rel=1e-3)
    with pytest.raises(ValueError, match="huber_delta"):
        LossConfig(depth_norm="huber", huber_delta=0.0)


def test_front_weight_charges_errors_towards_the_camera_more_and_moves_the_best_guess_behind():
    """Under L1 with front weight w the best constant guess is the w/(1+w) quantile of the truth
    (a pinball loss): half the pixels' truth 0.2 m deeper than the others', w = 3 puts the best
    shift at the deeper half, where the symmetric loss is indifferent between the two."""
    batch = _batch()
    front = DFNetLoss(LossConfig(beta=0.0, depth_norm="l1", front_weight=3.0))
    truth = batch["depth_gt"]
    assert front(truth - 0.1, batch)[1]["loss_depth"] == pytest.approx(0.3, rel=1e-4)  # in front: ×3
    assert front(truth + 0.1, batch)[1]["loss_depth"] == pytest.approx(0.1, rel=1e-4)  # behind: ×1
    deeper = truth.clone()
    deeper[:, : deeper.shape[1] // 2] += 0.2
    batch = dict(batch, depth_gt=deeper)
    shifts = torch.linspace(-0.05, 0.25, 31)
    best = shifts[int(torch.stack([front(truth + s, batch)[0] for s in shifts]).argmin())].item()
    assert best == pytest.approx(0.2, abs=0.011)
    with pytest.raises(ValueError, match="front_weight"):
        LossConfig(front_weight=0.0)


def test_mask_weight_weights_the_transparent_pixels():
    """A quarter of the pixels transparent and 0.1 m off, the rest exact: the plain mean is
    0.01/4 m²; with weight 3 the glass has 3·0.25 of 1.5 of the weight, so 0.005 m²."""
    batch = _batch()
    glass = torch.zeros_like(batch["loss_mask"])
    glass[:, : glass.shape[1] // 4] = True
    batch["depth_gt_mask"] = glass
    pred = batch["depth_gt"] + 0.1 * glass
    plain = DFNetLoss(LossConfig(beta=0.0))(pred, batch)[1]["loss_depth"]
    weighted = DFNetLoss(LossConfig(beta=0.0, mask_weight=3.0))(pred, batch)[1]["loss_depth"]
    assert plain == pytest.approx(0.0025, rel=1e-4) and weighted == pytest.approx(0.005, rel=1e-4)
    with pytest.raises(ValueError, match="mask_weight"):
        LossConfig(mask_weight=0.0)


def test_tall_weight_charges_the_glass_by_its_true_height():
    """A camera 0.6 m above a flat table, looking straight down: the glass's true points at
    heights 0, 7.5 cm and 30 cm get weights 1, 1 + w/2 and 1 + w (full at ``tall_scale_m``
    = 15 cm); the table keeps 1, and so does an image whose plane fit failed."""
    b, h, w = 2, 4, 6
    height = torch.zeros(b, h, w)
    height[:, 0, 0], height[:, 1, 1], height[:, 2, 2] = 0.0, 0.075, 0.3
    glass = torch.zeros(b, h, w, dtype=torch.bool)
    glass[:, 0, 0] = glass[:, 1, 1] = glass[:, 2, 2] = True
    f = torch.full((b,), 50.0)
    batch = {"depth_gt": 0.6 - height, "depth_gt_mask": glass, "loss_mask": torch.ones(b, h, w, dtype=torch.bool),
             "fx": f, "fy": f, "cx": torch.full((b,), 2.5), "cy": torch.full((b,), 1.5),
             "plane": torch.tensor([[0.0, 0.0, 1.0, 0.6]] * b), "plane_ok": torch.tensor([True, False])}
    weights = DFNetLoss(LossConfig(tall_weight=2.0))._tall_weight(batch["depth_gt"], batch)
    assert weights[0, 0, 0].item() == pytest.approx(1.0, abs=1e-5)
    assert weights[0, 1, 1].item() == pytest.approx(2.0, abs=1e-5)
    assert weights[0, 2, 2].item() == pytest.approx(3.0, abs=1e-5)
    assert weights[0, 3, 5].item() == 1.0 and (weights[1] == 1.0).all()
    # the loss is the weighted mean: a 1 cm error on the tallest pixel alone counts 3 times
    pred = batch["depth_gt"].clone()
    pred[:, 2, 2] += 0.01
    plain = DFNetLoss(LossConfig(beta=0.0))(pred, batch)[1]["loss_depth"]
    tall = DFNetLoss(LossConfig(beta=0.0, tall_weight=2.0))(pred, batch)[1]["loss_depth"]
    n = h * w
    assert plain == pytest.approx(1e-4 / n, rel=1e-4)
    assert tall == pytest.approx((1e-4 / n * 3 / ((n + 3) / n) + 1e-4 / n) / 2, rel=1e-4)
    assert DFNetLoss(LossConfig())._tall_weight(batch["depth_gt"], batch) is None
    with pytest.raises(ValueError, match="table plane"):
        DFNetLoss(LossConfig(tall_weight=1.0))(pred, {k: v for k, v in batch.items() if k != "plane"})
    with pytest.raises(ValueError, match="tall_weight"):
        LossConfig(tall_weight=-1.0)


def test_height_gradient_loss_charges_a_flattened_wall_not_a_shifted_one():
    """A glass wall whose true height climbs 2 mm a row, 10 rows: a prediction shifted by a constant
    costs nothing (only the change is compared), one flattened to its mean costs the 2 mm slope on
    every vertical pair (54 of the 104 pairs; the horizontal ones agree), and a 5 cm step in the truth
    (a rim against the inside) is not compared."""
    rows = torch.arange(10, dtype=torch.float32)
    true = (0.002 * rows)[:, None].expand(10, 6).clone()[None]
    glass = torch.ones_like(true, dtype=torch.bool)
    assert height_gradient_loss(true + 0.03, true, glass).item() == pytest.approx(0.0, abs=1e-7)
    flat = torch.full_like(true, float(true.mean()))
    pairs_v, pairs_h = 9 * 6, 10 * 5
    expected = 0.002 * pairs_v / (pairs_v + pairs_h)
    assert height_gradient_loss(flat, true, glass).item() == pytest.approx(expected, rel=1e-4)
    stepped = true.clone()
    stepped[:, 5:] += 0.05
    assert height_gradient_loss(true, stepped, glass).item() == pytest.approx(0.0, abs=1e-7)
    # only pairs inside the mask count; an image without any pair does not dilute the mean
    two = torch.cat([true, true])
    mask = torch.stack([glass[0], torch.zeros_like(glass[0])])
    assert height_gradient_loss(torch.cat([flat, flat]), two, mask).item() == pytest.approx(expected, rel=1e-4)
    assert height_gradient_loss(flat, true, torch.zeros_like(glass)).item() == 0.0


def test_height_gradient_term_reads_the_height_and_the_plane():
    """Through DFNetLoss: the camera 0.6 m above a flat table looking down, the glass's true depth
    0.6 − h; the term compares the network's height part to those heights, and without a height
    part or a plane it is an error, not a silent zero."""
    b, h, w = 1, 8, 8
    rows = torch.arange(h, dtype=torch.float32)
    true_h = (0.004 * rows)[:, None].expand(h, w).clone()[None]
    f = torch.full((b,), 500.0)
    batch = {"depth_gt": 0.6 - true_h, "depth_gt_mask": torch.ones(b, h, w, dtype=torch.bool),
             "loss_mask": torch.ones(b, h, w, dtype=torch.bool), "fx": f, "fy": f,
             "cx": torch.full((b,), 3.5), "cy": torch.full((b,), 3.5),
             "plane": torch.tensor([[0.0, 0.0, 1.0, 0.6]]), "plane_ok": torch.tensor([True])}
    loss = DFNetLoss(LossConfig(beta=0.0, height_grad_weight=1.0))
    right = {"depth": batch["depth_gt"], "height": true_h, "mask_logit": None}
    flat = {"depth": batch["depth_gt"], "height": torch.zeros_like(true_h), "mask_logit": None}
    assert loss(right, batch)[1]["loss_height_grad"] == pytest.approx(0.0, abs=1e-5)
    assert loss(flat, batch)[1]["loss_height_grad"] == pytest.approx(0.004 * 56 / 112, rel=1e-3)
    with pytest.raises(ValueError, match="height_grad_weight"):
        loss(batch["depth_gt"], batch)
    with pytest.raises(ValueError, match="height_grad_weight"):
        loss(right, {k: v for k, v in batch.items() if k != "plane"})
    with pytest.raises(ValueError, match="height_grad"):
        LossConfig(height_grad_weight=-1.0)


def test_loss_gradients_finite_with_holes():
    batch = _batch()
    batch["depth_gt"][:, :5, :5] = 0
    batch["loss_mask"] = batch["depth_gt"] > 0
    pred = torch.zeros_like(batch["depth_gt"]).requires_grad_(True)
    total, _ = DFNetLoss()(pred, batch)
    total.backward()
    assert torch.isfinite(pred.grad).all()


def test_optimisation_lowers_loss_on_fixed_batch():
    torch.manual_seed(0)
    model = DFNet()
    batch = _batch(b=2, h=32, w=48)
    loss_fn = DFNetLoss()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(8):
        loss, parts = loss_fn(model(batch["rgb"], batch["depth"]), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(parts["loss"])
    assert losses[-1] < 0.5 * losses[0]


def test_flop_count_matches_design_figure():
    from transcg.benchmark import count_flops, max_relative_metric_diff

    conv = torch.nn.Conv2d(4, 8, 3, padding=1)
    assert count_flops(conv, torch.rand(1, 4, 5, 6)) == 2 * 8 * 5 * 6 * 4 * 9
    flops = count_flops(DFNet().eval(), *_inputs(1, 240, 320))
    assert flops == pytest.approx(22.3e9, rel=0.01)  # docs/architecture.md#dfnet
    ref = {"rmse": 0.02, "rel": 0.03, "mae": 0.01, "delta_1.05": 80.0, "delta_1.10": 95.0, "delta_1.25": 99.0}
    assert max_relative_metric_diff(dict(ref, mae=0.0101), ref) == pytest.approx(0.01)


# --- GatedHeightDFNet: the DFNet backbone with a transparency gate and a height target -----------------------

from transcg.gated_dfnet import GatedHeightConfig, GatedHeightDFNet  # noqa: E402
from transcg.loss import mask_bce  # noqa: E402

SMALL = {"hidden": 16, "num_layers": 2, "growth": 4}


def _table_scene(b=2, h=48, w=64, f=60.0):
    """Depth (B, H, W) of a table seen from 60° elevation, 0.6 m away, with holes; intrinsics (B, 4)."""
    normal = torch.tensor([0.0, np.sin(np.radians(60.0)), np.cos(np.radians(60.0))], dtype=torch.float32)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    rays = torch.stack([(u - w / 2) / f, (v - h / 2) / f, torch.ones_like(u)])
    depth = (0.6 / (normal[:, None, None] * rays).sum(0)).expand(b, h, w).clone()
    depth[:, ::6, ::5] = 0.0
    return depth, torch.tensor([[f, f, w / 2, h / 2]]).expand(b, 4), normal, rays


def _set_output(net, value_bias, gate_bias=None):
    conv = net.backbone.head[-1]
    with torch.no_grad():
        conv.weight.zero_()
        conv.bias[0] = value_bias
        if gate_bias is not None:
            conv.bias[1] = gate_bias


def test_untrained_gated_network_keeps_the_sensor_depth():
    depth, intr, _, _ = _table_scene()
    rgb = torch.rand(2, 3, 48, 64)
    base = fill_missing_depth(depth[:, None])[:, 0]
    residual = GatedHeightDFNet(GatedHeightConfig(**SMALL, target="residual")).eval()
    with torch.no_grad():
        torch.testing.assert_close(residual(rgb, depth), base, atol=1e-6, rtol=0)
        parts = GatedHeightDFNet(GatedHeightConfig(**SMALL)).eval()(rgb, depth, intr, return_parts=True)
    gate = torch.sigmoid(parts["mask_logit"])
    assert torch.allclose(gate, torch.full_like(gate, 1 / (1 + np.exp(3.0))))  # gate_bias −3: m ≈ 0.047
    assert parts["plane_ok"].all() and not parts["fallback"].any()


def test_height_target_puts_the_depth_on_the_raised_plane():
    """With the gate open and a constant 0.1 m height, every pixel's depth is where its ray meets
    the table raised by 0.1 m: z = (d − h) / (n·r)."""
    depth, intr, normal, rays = _table_scene()
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL, h_max_m=0.3)).eval()
    _set_output(net, value_bias=float(np.log(1 / 2)), gate_bias=30.0)  # sigmoid = 1/3: h = 0.1 m
    with torch.no_grad():
        parts = net(torch.rand(2, 3, 48, 64), depth, intr, return_parts=True)
    expected = (0.6 - 0.1) / (normal[:, None, None] * rays).sum(0)
    torch.testing.assert_close(parts["height"], torch.full_like(depth, 0.1), atol=1e-6, rtol=0)
    torch.testing.assert_close(parts["depth"], expected.expand_as(depth), atol=2e-4, rtol=0)
    # a plane given by the caller (the dataset's) replaces the fit
    plane = (torch.cat([normal, torch.tensor([0.5])]).expand(2, 4), torch.tensor([True, False]))
    with torch.no_grad():
        given = net(torch.rand(2, 3, 48, 64), depth, intr, plane=plane, return_parts=True)
    torch.testing.assert_close(given["depth"][0], ((0.5 - 0.1) / (normal[:, None, None] * rays).sum(0)), atol=2e-4, rtol=0)
    torch.testing.assert_close(given["depth"][1], given["base"][1])  # its fit failed: the sensor's depth


def test_a_failed_plane_fit_falls_back_to_the_sensor_depth_without_nan():
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL)).eval()
    _set_output(net, value_bias=0.0, gate_bias=30.0)
    depth = torch.rand(1, 48, 64) + 0.4  # no plane in it
    depth[0, :4] = 0.0
    with torch.no_grad():
        parts = net(torch.rand(1, 3, 48, 64), depth, return_parts=True)  # default intrinsics
    assert not parts["plane_ok"].any() and parts["fallback"].all()
    torch.testing.assert_close(parts["depth"], parts["base"])
    assert torch.isfinite(parts["depth"]).all()


def test_height_input_gives_the_backbone_each_reading_above_the_table():
    """A 5 cm box on the tilted table: the backbone reads a level camera's depth, the reference on
    the table and 5 cm less on the box, 0 in the holes, and 0 everywhere in a frame whose plane fit
    failed; the depth input is the raw depth itself."""
    from transcg.gated_dfnet import HEIGHT_INPUT_REFERENCE_M

    depth, intr, normal, rays = _table_scene()
    box = (slice(10, 20), slice(20, 30))
    depth[:, box[0], box[1]] = ((0.6 - 0.05) / (normal[:, None, None] * rays).sum(0))[box]
    depth[:, 12, 21] = 0.0  # a hole on the box
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL, backbone_input="height"))
    seen = {}

    def backbone(rgb, d):  # records what the backbone reads
        seen["d"] = d[:, 0]
        return torch.zeros(len(d), 2, *d.shape[-2:])

    net.backbone._forward_padded = backbone
    plane = (torch.cat([normal, torch.tensor([0.6])]).expand(2, 4), torch.tensor([True, False]))
    with torch.no_grad():
        net(torch.rand(2, 3, 48, 64), depth, intr, plane=plane)
    got, hole = seen["d"], depth == 0
    expected = torch.full_like(depth[0], HEIGHT_INPUT_REFERENCE_M)
    expected[box] -= 0.05
    expected[hole[0]] = 0.0
    torch.testing.assert_close(got[0], expected, atol=1e-5, rtol=0)
    assert (got[1] == 0).all()  # no plane, no height
    plain = GatedHeightDFNet(GatedHeightConfig(**SMALL))
    torch.testing.assert_close(plain.backbone_input(depth, None), depth, atol=0, rtol=0)
    assert "backbone_input" not in plain.settings.to_dict()  # earlier weights' configs unchanged
    assert GatedHeightConfig.from_dict(net.settings.to_dict()) == net.settings
    with pytest.raises(ValueError, match="backbone_input"):
        GatedHeightConfig(backbone_input="height", target="residual")
    with pytest.raises(ValueError, match="backbone_input"):
        GatedHeightConfig(backbone_input="disparity")


def test_gated_weights_round_trip_through_load_dfnet_and_the_inference_path(tmp_path):
    from transcg.infer import DepthCompleter

    torch.manual_seed(0)
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL, h_max_m=0.25))
    with torch.no_grad():
        net.backbone.head[-1].weight.normal_(0, 0.05)  # a non-trivial output
        net.backbone.head[-1].bias[1] = 3.0  # the gate mostly open
    net.eval()
    save_weights(net, tmp_path / "g.safetensors", metadata={"epoch": 3})
    weights_config_path(tmp_path / "g.safetensors").unlink()  # the header alone says what it is
    loaded = load_dfnet(tmp_path / "g.safetensors")
    assert isinstance(loaded, GatedHeightDFNet) and loaded.settings == net.settings
    depth, intr, _, _ = _table_scene(1)
    rgb = torch.rand(1, 3, 48, 64)
    with torch.no_grad():
        expected = net(rgb, depth, intr)
        torch.testing.assert_close(loaded(rgb, depth, intr), expected)
        fast = build_inference_model(loaded, "auto")
        torch.testing.assert_close(fast(rgb, depth, intr), expected, atol=1e-4, rtol=0)
    completer = DepthCompleter(tmp_path / "g.safetensors", device="cpu", image_size=(64, 48))
    assert completer.precision == "fp32"
    rgb8 = (rgb[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    out = completer.complete(rgb8, depth[0].numpy())
    assert out.shape == (48, 64) and np.isfinite(out).all() and (out > 0).all()
    from transcg.geometry import scale_intrinsics

    K1 = np.array([[60.0, 0, 32.0], [0, 60.0, 24.0], [0, 0, 1]])  # the scene's camera
    at_k1 = completer.complete(rgb8, depth[0].numpy(), K=K1)
    assert np.abs(at_k1 - out).max() > 1e-3  # the intrinsics reach the network
    big = completer.complete(np.repeat(np.repeat(rgb8, 2, 0), 2, 1), np.repeat(np.repeat(depth[0].numpy(), 2, 0), 2, 1),
                             K=scale_intrinsics(K1, (64, 48), (128, 96)))  # the same camera at twice the size
    np.testing.assert_allclose(big[::2, ::2], at_k1, atol=1e-4)


def test_dfnet_weights_start_the_backbone_but_its_last_convolution():
    dfnet = DFNet(**SMALL)
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL))
    net.load_backbone(dfnet)
    mine, theirs = net.backbone.state_dict(), dfnet.state_dict()
    for key in theirs:
        if not key.startswith("head.1."):
            torch.testing.assert_close(mine[key], theirs[key], atol=0, rtol=0)
    assert mine["head.1.weight"].shape == (2, 16, 1, 1) and mine["head.1.weight"].abs().max() == 0
    with pytest.raises(ValueError, match="does not fit"):
        net.load_backbone(DFNet(hidden=8, num_layers=2, growth=4))
    with pytest.raises(ValueError, match="target"):
        GatedHeightConfig(target="disparity")
    with pytest.raises(ValueError, match="unknown"):
        GatedHeightConfig.from_dict({"gated": True})


def test_gate_bce_trains_the_gate_towards_the_mask():
    batch = _batch(b=1, h=48, w=64)
    mask = torch.zeros(1, 48, 64, dtype=torch.bool)
    mask[:, 10:30, 20:40] = True
    batch["depth_gt_mask"] = mask
    logit = torch.zeros(1, 48, 64, requires_grad=True)
    loss = DFNetLoss(LossConfig(beta=0.0, mask_bce_weight=0.5))
    total, parts = loss({"depth": batch["depth_gt"].clone(), "mask_logit": logit}, batch)
    assert parts["loss_mask"] == pytest.approx(np.log(2.0), rel=1e-5)  # sigmoid(0) = 1/2 everywhere
    assert total.item() == pytest.approx(0.5 * np.log(2.0), rel=1e-5)
    total.backward()
    assert (logit.grad[mask] < 0).all() and (logit.grad[~mask] > 0).all()
    assert mask_bce(torch.where(mask, 20.0, -20.0), mask).item() < 1e-6
    assert "loss_mask" not in DFNetLoss(LossConfig(beta=0.0))({"depth": batch["depth_gt"], "mask_logit": logit}, batch)[1]


def test_gate_cutoff_keeps_the_sensor_depth_exactly_where_the_gate_is_low():
    depth, intr, _, _ = _table_scene(1)
    net = GatedHeightDFNet(GatedHeightConfig(**SMALL, gate_cutoff=0.1)).eval()  # gate_bias −3: m ≈ 0.047
    with torch.no_grad():
        parts = net(torch.rand(1, 3, 48, 64), depth, intr, return_parts=True)
        assert torch.equal(parts["depth"], parts["base"])
        _set_output(net, value_bias=0.0, gate_bias=-1.0)  # m ≈ 0.27: blended
        assert not torch.equal(net(torch.rand(1, 3, 48, 64), depth, intr), parts["base"])
    with pytest.raises(ValueError, match="gate_cutoff"):
        GatedHeightConfig(gate_cutoff=1.0)


def test_prediction_loss_trains_the_ungated_prediction_on_the_glass_only():
    batch = _batch(b=1, h=48, w=64)
    mask = torch.zeros(1, 48, 64, dtype=torch.bool)
    mask[:, 10:30, 20:40] = True
    batch["depth_gt_mask"] = mask
    prediction = (batch["depth_gt"] + 0.1).requires_grad_(True)
    parts_in = {"depth": batch["depth_gt"].clone(), "mask_logit": torch.zeros(1, 48, 64), "prediction": prediction}
    total, parts = DFNetLoss(LossConfig(beta=0.0, prediction_weight=2.0))(parts_in, batch)
    assert parts["loss_prediction"] == pytest.approx(0.01, rel=1e-4) and total.item() == pytest.approx(0.02, rel=1e-4)
    total.backward()
    assert (prediction.grad[mask] > 0).all() and (prediction.grad[~mask] == 0).all()
