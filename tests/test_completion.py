"""The depth-completion protocol (transcg.completion), the depth sources built through it
(grasping.depth_sources) and the degraded oracles (grasping.degraded), on synthetic depth with
known answers."""

from __future__ import annotations

import numpy as np
import pytest

from grasping.degraded import DegradedConfig, DegradedDepth, degrade, parse_degraded, ray_cosines, smooth_field
from grasping.depth_sources import (FrameDepth, build_completion, check_depth_spec, cloud_phantom_fraction,
                                    glass_rmse, spec_uses_rgb, spec_uses_sensor, split_depth_list)
from grasping.device_protocols import Frame
from grasping.pipeline import PipelineConfig, make_depth_source
from transcg.completion import (CompletionOutputError, DepthCompletion, GroundTruth, check_completion_output,
                                complete_batch, run_completion)

H, W = 120, 160
K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])


def _plane(z: float = 0.7) -> np.ndarray:
    return np.full((H, W), z, np.float32)


def _mask() -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[30:90, 40:120] = True
    return m


def _frame(depth_gt, mask, raw=None) -> Frame:
    raw = depth_gt.copy() if raw is None else raw
    return Frame(np.zeros((H, W, 3), np.uint8), raw, K, np.eye(4), extras={"depth_gt": depth_gt, "mask": mask})


class Spy:
    """A user plug-in that records what it was called with."""

    name, config = "spy", {"k": 1}

    def __init__(self, out=None):
        self.calls, self.out = [], out

    def complete(self, rgb, depth_m, K, **kwargs):
        self.calls.append(kwargs)
        return depth_m.copy() if self.out is None else self.out


# -- the protocol --------------------------------------------------------------------------------
def test_sources_implement_the_protocol_and_plug_ins_never_see_the_truth():
    for spec in ("raw", "inpaint", "gt", "degraded:bias=0.02"):
        source = build_completion(spec)
        assert isinstance(source, DepthCompletion) and isinstance(source.name, str) and isinstance(source.config, dict)
    spy = Spy()
    depth = FrameDepth(spy)(_frame(_plane(), _mask()), seed=3)
    assert spy.calls == [{}] and depth.dtype == np.float32  # no truth= for a non-oracle
    assert np.array_equal(make_depth_source("gt")(_frame(_plane(0.6), _mask(), raw=_plane())), _plane(0.6))


def test_oracles_need_ground_truth_and_name_themselves():
    frame = Frame(np.zeros((H, W, 3), np.uint8), _plane(), K, np.eye(4))
    with pytest.raises(ValueError, match="'degraded:bias=0.02' needs ground-truth"):
        make_depth_source("degraded:bias=0.02")(frame)
    with pytest.raises(ValueError, match="needs ground-truth"):
        run_completion(build_completion("gt"), frame.rgb, frame.depth_m, K)


@pytest.mark.parametrize("out, match", [
    (np.full((H, W), 700.0, np.float32), "millimetres"),
    (np.full((H, W), np.nan, np.float32), "NaN"),
    (np.zeros((H, W - 1), np.float32), "shape"),
    (np.full((H, W), 700, np.uint16), "dtype"),
    ([[0.5]], "list"),
    (-_plane(), "negative"),
])
def test_bad_outputs_are_errors_naming_the_source(out, match):
    with pytest.raises(CompletionOutputError, match=match) as err:
        FrameDepth(Spy(out))(_frame(_plane(), _mask()))
    assert "'spy'" in str(err.value)


def test_check_completion_output_keeps_good_depth_and_converts_float64():
    good = np.where(_mask(), 0.0, 0.7)
    out = check_completion_output(good, (H, W), "x")
    assert out.dtype == np.float32 and np.array_equal(out, good.astype(np.float32))


def test_batch_uses_the_sources_batch_method_or_loops():
    class Batched(Spy):
        def complete_batch(self, rgbs, depths, Ks):
            self.calls.append("batch")
            return depths + 0.1

    rgbs, depths = np.zeros((2, H, W, 3), np.uint8), np.stack([_plane(0.5), _plane(0.6)])
    b = Batched()
    assert np.allclose(complete_batch(b, rgbs, depths, [K, K]), depths + 0.1) and b.calls == ["batch"]
    loop = Spy()
    assert np.array_equal(complete_batch(loop, rgbs, depths, [K, K]), depths) and len(loop.calls) == 2
    with pytest.raises(ValueError, match="uses ground truth"):
        complete_batch(build_completion("gt"), rgbs, depths, [K, K])


def test_depth_completer_is_a_protocol_source():
    from transcg.infer import DepthCompleter
    from transcg.model import DFNet

    completer = DepthCompleter(model=DFNet(hidden=16, num_layers=2, growth=4), device="cpu", precision="fp32",
                               image_size=(64, 48))
    assert isinstance(completer, DepthCompletion) and completer.name == "dfnet"
    assert completer.config["image_size"] == [64, 48] and completer.config["weights"] is None
    out = run_completion(completer, np.zeros((H, W, 3), np.uint8), _plane(), K)
    assert out.shape == (H, W) and out.dtype == np.float32
    assert complete_batch(completer, np.zeros((2, H, W, 3), np.uint8), np.stack([_plane()] * 2), [K, K]).shape == (2, H, W)


# -- specs ---------------------------------------------------------------------------------------
def test_specs_parse_round_trip_and_split_from_a_comma_list():
    c = parse_degraded("degraded:bias=0.02,noise=0.01,corr=6,boundary=-2,seed=3")
    assert (c.bias_m, c.noise_sigma_m, c.noise_corr_px, c.boundary_px, c.seed) == (0.02, 0.01, 6.0, -2, 3)
    assert parse_degraded(c.spec()) == c and DegradedConfig().spec() == "degraded"
    assert split_depth_list("raw, degraded:bias=0.02,noise=0.01 ,gt,degraded:phantom=0.1") == (
        "raw", "degraded:bias=0.02,noise=0.01", "gt", "degraded:phantom=0.1")
    assert PipelineConfig(depth="degraded:holes=0.2").depth == "degraded:holes=0.2"
    assert not spec_uses_sensor("degraded:bias=0.01") and spec_uses_sensor("raw")
    assert not spec_uses_rgb("inpaint") and spec_uses_rgb("dfnet") and spec_uses_rgb("my.module:factory")
    for bad, match in (("degraded:bais=0.02", "bais"), ("degraded:bias=two", "not a number"),
                       ("degraded:holes=1.5", "hole_fraction"), ("sonar", "one of")):
        with pytest.raises(ValueError, match=match):
            check_depth_spec(bad)


# -- degraded oracles: known answers -------------------------------------------------------------
def test_all_zero_is_exactly_the_ground_truth():
    rng = np.random.default_rng(0)
    gt = (0.5 + 0.3 * rng.random((H, W))).astype(np.float32)
    gt[:5] = 0.0
    out = DegradedDepth().complete(None, None, K, truth=GroundTruth(gt, _mask(), seed=7))
    assert out.tobytes() == gt.tobytes()


def test_bias_moves_z_by_the_bias_times_the_rays_cosine():
    out = degrade(_plane(0.7), _mask(), K, DegradedConfig(bias_m=0.02))
    cos = ray_cosines((H, W), K)
    m = _mask()
    assert np.allclose(out[m], 0.7 - 0.02 * cos[m], atol=1e-6) and np.array_equal(out[~m], _plane()[~m])
    assert out[60, 80] == pytest.approx(0.68, abs=1e-6)  # the principal point: cos = 1
    assert 0.7 - out[30, 40] == pytest.approx(0.02 / np.sqrt(1 + 0.4 ** 2 + 0.3 ** 2), abs=1e-6)
    away = degrade(_plane(0.7), _mask(), K, DegradedConfig(bias_m=-0.03))
    assert away[60, 80] == pytest.approx(0.73, abs=1e-6)


def test_noise_has_its_sigma_and_correlation_length():
    corr = 6.0
    field = smooth_field(np.random.default_rng(1), (512, 512), corr)
    assert field.std() == pytest.approx(1.0) and abs(field.mean()) < 1e-9
    lag = int(corr)
    rho = np.mean(field[:, lag:] * field[:, :-lag]) / field.var()
    assert rho == pytest.approx(np.exp(-0.5), abs=0.06)  # autocorrelation exp(-r²/2ℓ²) at r = ℓ
    big = np.full((512, 512), 0.7, np.float32)
    K2 = np.array([[1e5, 0, 256], [0, 1e5, 256], [0, 0, 1]])  # rays ~ parallel: z shift = ray shift
    out = degrade(big, np.ones_like(big, bool), K2, DegradedConfig(noise_sigma_m=0.01, noise_corr_px=corr))
    assert (0.7 - out).std() == pytest.approx(0.01, rel=0.02)


def test_holes_take_the_asked_fraction_of_the_mask_only():
    out = degrade(_plane(), _mask(), K, DegradedConfig(hole_fraction=0.25))
    m = _mask()
    assert (out[m] == 0).mean() == pytest.approx(0.25, abs=1 / m.sum()) and (out[~m] > 0).all()


def test_phantoms_lie_in_front_within_their_range_off_the_mask():
    cfg = DegradedConfig(phantom_fraction=0.2, phantom_near_m=0.04, phantom_far_m=0.08)
    out = degrade(_plane(), _mask(), K, cfg)
    m, moved = _mask(), out != _plane()
    assert not moved[m].any() and moved[~m].mean() == pytest.approx(0.2, abs=0.001)
    cos = ray_cosines((H, W), K)[moved]
    front = 0.7 - out[moved]
    assert (front > 0).all() and (front >= 0.04 * cos - 1e-6).all() and (front <= 0.08 * cos + 1e-6).all()


def test_boundaries_and_flying_pixels_act_at_edges():
    gt, m = _plane(0.9), _mask()
    gt[m] = 0.6  # a box standing 30 cm in front of the background
    grown = degrade(gt, m, K, DegradedConfig(boundary_px=2))
    assert grown[29, 60] == pytest.approx(0.6) and grown[26, 60] == pytest.approx(0.9)  # 2 px ring takes the glass
    shrunk = degrade(gt, m, K, DegradedConfig(boundary_px=-2))
    assert shrunk[31, 60] == pytest.approx(0.9) and shrunk[33, 60] == pytest.approx(0.6)
    flying = degrade(gt, m, K, DegradedConfig(flying_fraction=1.0))
    changed = flying != gt
    assert changed.any() and not changed[m].any() and ((flying[changed] >= 0.6) & (flying[changed] <= 0.9)).all()


def test_same_seed_same_errors_other_seed_other_errors():
    cfg = DegradedConfig(noise_sigma_m=0.01, hole_fraction=0.1, phantom_fraction=0.05)
    a = degrade(_plane(), _mask(), K, cfg, frame_seed=4)
    assert np.array_equal(a, degrade(_plane(), _mask(), K, cfg, frame_seed=4))
    assert not np.array_equal(a, degrade(_plane(), _mask(), K, cfg, frame_seed=5))
    # each kind has its own stream: adding holes leaves the noise of the other pixels as it was
    noisy = degrade(_plane(), _mask(), K, DegradedConfig(noise_sigma_m=0.01), frame_seed=4)
    holed = degrade(_plane(), _mask(), K, DegradedConfig(noise_sigma_m=0.01, hole_fraction=0.1), frame_seed=4)
    kept = holed > 0
    assert np.array_equal(noisy[kept], holed[kept])


# -- the figures every trial records -------------------------------------------------------------
def test_phantom_fraction_and_glass_rmse_of_known_depth():
    gt, m = _plane(0.7), _mask()
    depth = gt.copy()
    depth[:10] = 0.65  # 5 cm in front: phantoms
    depth[10:20] = 0.68  # 2 cm in front: not phantoms
    index = np.arange(H * W)
    assert cloud_phantom_fraction(depth, gt, index) == pytest.approx(10 / H)
    assert cloud_phantom_fraction(depth, np.zeros_like(gt), index) is None
    # the phantoms of a region and of the rest add up to all; counted over the whole cloud
    upper = np.zeros((H, W), dtype=bool)
    upper[:5] = True
    assert cloud_phantom_fraction(depth, gt, index, region=upper) == pytest.approx(5 / H)
    assert cloud_phantom_fraction(depth, gt, index, region=~upper) == pytest.approx(5 / H)
    holes = gt.copy()
    holes[m] = 0.0
    holes[30:60, 40:120] = 0.7  # half the mask right, half missing (counts as 0 m)
    assert glass_rmse(holes, gt, m) == pytest.approx(np.sqrt(0.5 * 0.7 ** 2))
    assert glass_rmse(gt, gt, np.zeros_like(m)) is None


def test_attempts_record_the_pipelines_phantom_share_and_glass_rmse(tmp_path):
    import csv
    import json

    from grasping.execute import GraspOutcome
    from grasping.grasp_group import Grasp
    from grasping.trials import AttemptResult, experiment_from_dict, format_table_v, run_experiment, write_csv, write_json

    row = Grasp(np.eye(4), 0.05, 0.02, score=0.8)

    class OneObject:
        def objects(self):
            return (1,)

        def remaining(self):
            return () if self.done else (1,)

        def capture(self):
            return Frame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), np.eye(3), np.eye(4))

        def attempt(self, grasp, frame):
            self.done = True
            return AttemptResult(GraspOutcome(True, "success", {}), 1, 1)

    class Policy:
        last = {"phantom_fraction": 0.25, "phantom_off_glass": 0.1, "glass_rmse_m": 0.031}

        def __call__(self, frame):
            return row

    table = OneObject()
    table.done = False
    exp = run_experiment(table, Policy())
    assert (exp.attempts[0].phantom_fraction, exp.attempts[0].glass_rmse_m) == (0.25, 0.031)
    assert exp.counts["phantom_fraction"] == 0.25 and exp.counts["glass_rmse_m"] == 0.031
    assert exp.attempts[0].phantom_off_glass == exp.counts["phantom_off_glass"] == 0.1
    write_json(tmp_path / "r.json", {"gt": [exp]}, {})
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["total"]["phantom_fraction"] == 0.25 and data["experiments"][0]["attempt_list"][0]["glass_rmse_m"] == 0.031
    assert experiment_from_dict(data["experiments"][0]) == exp  # a resumed run reads it back whole
    write_csv(tmp_path / "r.csv", {"gt": [exp]})
    (line,) = csv.DictReader((tmp_path / "r.csv").open())
    assert line["phantom_fraction"] == "0.25" and line["glass_rmse_m"] == "0.031" and line["phantom_off_glass"] == "0.1"
    assert "25.0 % (10.0 %)" in format_table_v([exp])
