"""Evaluate DFNet weights on a dataset split: the paper's Table II row and Fig. 5-like error maps."""

from __future__ import annotations

import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from transcg.convention import InputConvention, official_denormalise, official_normalise
from transcg.training_data import TransCGDataset
from transcg.fast_inference import build_inference_model, takes_intrinsics
from transcg.gated_dfnet import intrinsics_rows
from transcg.io import atomic_write_png
from transcg.metrics import METRIC_NAMES, MetricAccumulator
from transcg.model import DFNet, count_parameters


#: Pixel sets :class:`EvalConfig` can score, keyed to the dataset item's mask.
METRIC_REGIONS = {"mask": "initial_loss_mask", "all": "zero_mask"}


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate on: a TransCG-layout dataset split at the working size."""

    data_root: str
    split: str = "test"
    cameras: tuple[int, ...] = (1, 2)
    scene_types: tuple[str, ...] | None = None
    image_size: tuple[int, int] = (320, 240)
    depth_min: float = 0.3
    depth_max: float = 1.5
    max_samples: int | None = None
    precision: str = "fp32"
    device: str = "cpu"
    val_fraction: float = 0.1
    #: Pixels scored: "mask" = transparent mask ∩ valid ground truth (the paper's Table II);
    #: "all" = every valid ground-truth pixel (table and clutter too, which grasping also sees).
    region: str = "mask"

    def __post_init__(self):
        if self.region not in METRIC_REGIONS:
            raise ValueError(f"EvalConfig.region must be one of {METRIC_REGIONS}, got {self.region!r}")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"EvalConfig.max_samples must be >= 1 or None, got {self.max_samples}")


def model_size_mb(model: torch.nn.Module) -> float:
    """fp32 size of the parameters and buffers in MB (10⁶ bytes)."""
    tensors = list(model.parameters()) + list(model.buffers())
    return sum(t.numel() * 4 for t in tensors if t.is_floating_point()) / 1e6


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1e6 if sys.platform == "darwin" else peak * 1024 / 1e6


def _dataset(config: EvalConfig):
    ds = TransCGDataset(config.data_root, split=config.split, cameras=config.cameras,
                        scene_types=config.scene_types, image_size=config.image_size,
                        depth_min=config.depth_min, depth_max=config.depth_max, augment=False,
                        val_fraction=config.val_fraction if config.split != "test" else 0.0)
    if len(ds) == 0:
        raise ValueError(f"{config.data_root}: split {config.split!r} has no samples")
    return ds


#: Result groups of :func:`evaluate_predictor`: one per camera and both together.
CAMERA_GROUPS = {1: "D435", 2: "L515"}


def evaluate_predictor(predict, config: EvalConfig, on_sample=None, with_intrinsics: bool = False) -> dict[str, dict]:
    """Table II metrics of ``predict`` on the split, per camera and for all cameras together.

    Args:
        predict: ``(rgb (1,3,H,W) float [0,1], depth (1,H,W) metres) -> (1,H,W)`` depth in metres,
            torch tensors at the working size (raw depth, a baseline or a network).
        config: the split and working size.
        on_sample: ``on_sample(i, sample, pred)`` for every sample (pred: (H, W) float32 numpy).
        with_intrinsics: call ``predict(rgb, depth, K)`` with the sample's 3×3 float64 intrinsics
            at the working size (depth-completion plug-ins take them, ``transcg.plugins``).

    Returns:
        ``{"D435": r, "L515": r, "all": r}`` (cameras present only), each ``r`` holding the six
        metrics, ``num_images``, ``num_skipped`` and ``ms_per_image`` (median over images, the
        first one excluded as warm-up).
    """
    ds = _dataset(config)
    n = len(ds) if config.max_samples is None else min(len(ds), config.max_samples)
    accumulators = {"all": MetricAccumulator()}
    times = {"all": []}
    region = METRIC_REGIONS[config.region]
    with torch.inference_mode():
        for i in range(n):
            sample = ds[i]
            group = CAMERA_GROUPS[ds.samples[i][2]]
            rgb, depth = sample["rgb"][None], sample["depth"][None]
            args = (rgb, depth, sample_intrinsics(sample)) if with_intrinsics else (rgb, depth)
            start = time.perf_counter()
            pred = predict(*args)
            elapsed = time.perf_counter() - start
            pred = pred.cpu().float()
            for key in (group, "all"):
                accumulators.setdefault(key, MetricAccumulator()).update(
                    pred, sample["depth_gt"][None], sample[region][None])
                times.setdefault(key, []).append(elapsed)
            if on_sample is not None:
                on_sample(i, sample, pred[0].numpy())
    results = {}
    for key in [g for g in CAMERA_GROUPS.values() if g in accumulators] + ["all"]:
        result = accumulators[key].compute()
        warm = times[key][1:] if len(times[key]) > 1 else times[key]
        result["ms_per_image"] = 1000 * statistics.median(warm) if warm else float("nan")
        results[key] = result
    return results


def sample_intrinsics(sample: dict) -> np.ndarray:
    """3×3 float64 intrinsics of a ``TransCGDataset`` sample (its ``fx, fy, cx, cy``)."""
    fx, fy, cx, cy = (float(sample[k]) for k in ("fx", "fy", "cx", "cy"))
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def network_predictor(net):
    """``predict(rgb, depth, K)`` for :func:`evaluate_predictor` with ``with_intrinsics=True`` from a
    network module: a variant's (:func:`transcg.fast_inference.takes_intrinsics`) gets ``K``,
    DFNet ignores it."""
    variant = takes_intrinsics(net)

    def predict(rgb, depth, K=None):
        return net(rgb, depth, *(intrinsics_rows(K, len(depth)),) if variant and K is not None else ())

    return predict


def dfnet_predictor(model: DFNet, precision: str = "fp32", device="cpu", convention: InputConvention | None = None,
                    int8_calibration=None):
    """``predict`` for :func:`evaluate_predictor` from a DFNet (inference path at ``precision``).

    ``convention`` (:mod:`transcg.convention`; None = ours) is the weights' input convention: for
    ``"official"`` weights every image's depth (already at the working size and range-filtered by
    the dataset) gets the official normalisation and the output is mapped back to metres.
    ``int8_calibration``: the int8 path's scales (:mod:`transcg.int8`; None: the packaged weights').
    ``predict(rgb, depth, K=None)`` hands a variant (``transcg.gated_dfnet``, whose table plane is
    rayed through the camera) the 3×3 intrinsics ``K`` at the working size; DFNet ignores them.
    """
    device = torch.device(device)
    net = build_inference_model(model, precision, device, int8_calibration=int8_calibration)
    official = convention is not None and convention.official
    variant = takes_intrinsics(net)

    def predict(rgb, depth, K=None):
        if official:
            normed = [official_normalise(d.cpu().numpy(), convention) for d in depth]
            depth = torch.from_numpy(np.stack([n[0] for n in normed]))
        intrinsics = (intrinsics_rows(K, len(depth), device),) if variant and K is not None else ()
        pred = net(rgb.to(device), depth.to(device), *intrinsics)
        if official:
            pred = torch.stack([official_denormalise(p.float(), lo, hi, convention) for p, (_, lo, hi) in zip(pred, normed)])
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return pred

    return predict


def evaluate_model(model: DFNet, config: EvalConfig, on_sample=None,
                   convention: InputConvention | None = None, int8_calibration=None) -> dict[str, dict]:
    """:func:`evaluate_predictor` for a DFNet (inference path at ``config.precision``, input
    ``convention``, ``int8_calibration`` as for :func:`dfnet_predictor`), each group's result also
    holding peak memory (``peak_mb``, with ``peak_memory_kind``), ``size_mb`` and ``params``."""
    device = torch.device(config.device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    predict = dfnet_predictor(model, config.precision, device, convention, int8_calibration)
    groups = evaluate_predictor(predict, config, on_sample, with_intrinsics=True)
    extras = {
        "peak_mb": (torch.cuda.max_memory_allocated(device) / 1e6 if device.type == "cuda" else peak_rss_mb()),
        "peak_memory_kind": "cuda_allocated" if device.type == "cuda" else "process_rss",
        "size_mb": model_size_mb(model),
        "params": count_parameters(model),
    }
    return {key: {**result, **extras} for key, result in groups.items()}


TABLE_HEADER = (f"{'method':<12} {'RMSE':>7} {'REL':>7} {'MAE':>7} {'δ1.05':>7} {'δ1.10':>7} {'δ1.25':>7} "
                f"{'mem MB':>8} {'ms/img':>8} {'size MB':>8}")


def table_row(name: str, result: dict) -> str:
    """One Table II row; ``peak_mb`` / ``size_mb`` print as "-" where a method has none."""
    vals = [result[m] for m in METRIC_NAMES]

    def opt(key, fmt):
        return format(result[key], fmt) if result.get(key) is not None else f"{'-':>8}"

    return (f"{name:<12} {vals[0]:7.3f} {vals[1]:7.3f} {vals[2]:7.3f} {vals[3]:7.2f} {vals[4]:7.2f} {vals[5]:7.2f} "
            f"{opt('peak_mb', '8.0f')} {result['ms_per_image']:8.1f} {opt('size_mb', '8.2f')}")


def _colorize(values: np.ndarray, lo: float, hi: float, invalid: np.ndarray | None = None) -> np.ndarray:
    scaled = np.clip((values - lo) / (hi - lo), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_JET)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if invalid is not None:
        rgb[invalid] = 0
    return rgb


def error_map_strip(rgb: np.ndarray, raw: np.ndarray, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray,
                    depth_range=(0.3, 1.5), max_error_m: float = 0.1) -> np.ndarray:
    """A Fig. 5-like H×5W×3 uint8 strip: rgb | raw | refined | gt (jet over ``depth_range``) |
    |refined − gt| on the transparent mask (jet over 0…``max_error_m``; black elsewhere).

    rgb: H×W×3 uint8; raw, pred, gt: H×W metres; mask: H×W bool (evaluated pixels).
    """
    lo, hi = depth_range
    error = np.abs(pred - gt)
    panels = [rgb, _colorize(raw, lo, hi, raw <= 0), _colorize(pred, lo, hi),
              _colorize(gt, lo, hi, gt <= 0), _colorize(error, 0.0, max_error_m, ~mask)]
    return np.concatenate(panels, axis=1)


def _strip_of(sample: dict, pred: np.ndarray, depth_range) -> np.ndarray:
    rgb = (sample["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    return error_map_strip(rgb, sample["depth"].numpy(), pred, sample["depth_gt"].numpy(),
                           sample["initial_loss_mask"].numpy(), depth_range)


def error_map_writer(out_dir, num: int, depth_range=(0.3, 1.5)):
    """An ``on_sample`` callback writing :func:`error_map_strip` PNGs for the first ``num`` samples."""
    out_dir = Path(out_dir)

    def on_sample(i, sample, pred):
        if i < num:
            atomic_write_png(out_dir / f"error_map_{i:04d}.png", _strip_of(sample, pred, depth_range))

    return on_sample


#: Column titles of :func:`error_map_figure`.
FIGURE_COLUMNS = ("RGB", "raw depth", "DFNet", "ground truth", "|DFNet - gt| on glass, 0-10 cm")


def error_map_collector(indices, depth_range=(0.3, 1.5)):
    """``(on_sample, strips)``: the callback keeps the strips of the samples in ``indices``."""
    wanted, strips = set(int(i) for i in indices), {}

    def on_sample(i, sample, pred):
        if i in wanted:
            strips[i] = _strip_of(sample, pred, depth_range)

    return on_sample, strips


def error_map_figure(strips: list[np.ndarray]) -> np.ndarray:
    """Strips stacked under a title row naming the five columns (uint8 RGB)."""
    if not strips:
        raise ValueError("error_map_figure needs at least one strip")
    width = strips[0].shape[1]
    column = width // len(FIGURE_COLUMNS)
    header = np.full((28, width, 3), 255, np.uint8)
    for k, title in enumerate(FIGURE_COLUMNS):
        cv2.putText(header, title, (k * column + 6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([header, *strips], axis=0)
