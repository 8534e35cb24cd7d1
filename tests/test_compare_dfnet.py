"""scripts/compare_dfnet.py's mirror-image scoring (--flip): the mirror image gets the mirror camera."""

from __future__ import annotations

import torch

from tests.script_loader import load_script


def test_the_mirror_image_is_predicted_with_the_mirror_camera(tmp_path):
    from transcg.gated_dfnet import GatedHeightConfig, GatedHeightDFNet
    from transcg.weights_io import save_weights

    torch.manual_seed(0)
    # no gate: the output is the height rayed through the table plane, so it depends on cx
    save_weights(GatedHeightDFNet(GatedHeightConfig(hidden=16, num_layers=2, growth=4, gate=False)).eval(),
                 tmp_path / "w.safetensors")
    h, w = 48, 64
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    depth = 0.8 + 0.004 * v + 0.001 * u  # a table plane seen at a slant, not mirror-symmetric
    frame = {"rgb": torch.rand(3, h, w), "depth": depth, "fx": torch.tensor(60.0), "fy": torch.tensor(60.0),
             "cx": torch.tensor(20.0), "cy": torch.tensor(23.5)}
    mirror = {**frame, "rgb": frame["rgb"].flip(-1), "depth": depth.flip(-1), "cx": (w - 1) - frame["cx"]}
    script = load_script("compare_dfnet")
    plain, both, deeper = (script._predictor(tmp_path / "w.safetensors", flip) for flip in ("off", "mean", "deeper"))
    a, b = plain(frame), plain(mirror).flip(-1)  # b: the mirror image's prediction, mirrored back
    assert not torch.allclose(a, b)  # a network sees a mirror image differently
    torch.testing.assert_close(both(frame), 0.5 * (a + b))
    torch.testing.assert_close(deeper(frame), torch.maximum(a, b))


def test_truth_heights_and_tilt_are_measured_from_the_table_the_ground_truth_shows():
    # a camera 0.6 m above a table, looking straight down, and a 5 cm tall box top in the middle
    h, w, f = 60, 80, 70.0
    depth = torch.full((h, w), 0.6, dtype=torch.float64)
    depth[20:40, 30:50] = 0.55
    frame = {"depth_gt": depth, "fx": torch.tensor(f), "fy": torch.tensor(f), "cx": torch.tensor(39.5),
             "cy": torch.tensor(29.5)}
    script = load_script("compare_dfnet")
    height, tilt = script._truth_geometry(frame)
    torch.testing.assert_close(height[0, 0].item(), 0.0, atol=1e-6, rtol=0)
    torch.testing.assert_close(height[30, 40].item(), 0.05, atol=1e-6, rtol=0)
    assert tilt < 0.01
    # the same table seen 30 degrees off its normal: normal (0, sin 30°, cos 30°), 0.6 m away
    y = (torch.arange(h, dtype=torch.float64)[:, None] - 29.5) / f
    frame["depth_gt"] = (0.6 / (0.5 * y + 3 ** 0.5 / 2)).expand(h, w).clone()
    assert abs(script._truth_geometry(frame)[1] - 30.0) < 0.01
    frame["depth_gt"] = torch.zeros(h, w, dtype=torch.float64)  # nothing to fit: no heights, not zeros
    height, tilt = script._truth_geometry(frame)
    assert torch.isnan(height).all() and tilt != tilt
