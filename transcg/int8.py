"""int8 DFNet inference: post-training static quantisation with torch's own oneDNN backend.

On a CPU without AVX-512 (an AMD EPYC, an older Intel) fp32 convolutions are near the FLOP bound
and NNPACK's Winograd path still needs about 0.65× the time of the plain fp32 forward. int8 weights
and activations halve the bytes and, with oneDNN's int8 kernels, about halve the time of every
convolution (AVX2: ``vpmaddubsw``, 32 multiply-adds an instruction against fp32 FMA's 8). This
module builds that network with torch's FX graph mode quantisation (``prepare_fx``/``convert_fx``,
in the torch wheel: no extra dependency):

- the network is DFNet (:mod:`transcg.model`) with each BatchNorm folded into its convolution and
  every conv + ReLU one fused ``ConvReLU2d`` (FX's own fusion), each DUC's output channels
  reordered (i, j, c) so that the PixelShuffle is one permute-copy of an NHWC int8 map;
- weights int8 per output channel, symmetric, **7 bits** (−64…63): without VNNI, oneDNN sums pairs of
  u8 × s8 products in a saturating int16 (``vpmaddubsw``), which 8-bit weights overflow
  (255 · 127 · 2 > 32767); with 7 bits it cannot (255 · 64 · 2 ≤ 32768), and AVX2 and AMX give the
  same metrics (0.53 % off fp32 on the test split on both);
- activations uint8 per tensor, scales from histograms of calibration frames
  (``HistogramObserver``); every dense block's inputs share one scale, so its concatenations copy
  bytes without requantising; the depth pyramid is resized in fp32 and quantised where it joins;
- the last 1×1 convolution (64 → 1, depth in metres) stays fp32: an 8-bit depth would be rounded
  to steps of about 6 mm.

The activation scales are data, not code: :func:`calibrate` measures them on a few frames and
:meth:`Int8Calibration.save` writes them to a small JSON beside the weights
(``scripts/calibrate_int8.py``; the packaged ``transcg/weights/dfnet_paper.int8.json`` belongs to
``dfnet_paper.safetensors``, matched by a fingerprint of the weights). A network built from a
calibration needs no data at run time. For weights without one, ``precision="auto"`` on a CPU
without native bf16 calls :func:`auto_calibrate` once: scales measured on the packaged held-out
sample (:func:`heldout_batch`, scenes no weights were trained on) or on frames the caller passes,
int8's six metrics checked against fp32 on that sample (:data:`AUTO_TOLERANCE`, 1 %), the result
cached as ``<stem>.int8.json`` beside the weights (or in :func:`user_cache_dir`); a failed check is
cached too and gives the fastest fp32 path with a warning (:func:`transcg.fast_inference.resolve_dfnet_path`).
An explicit ``precision="int8"`` for weights without scales still calibrates on synthetic frames
(:func:`synthetic_frames`) with a warning: on the shipped weights those were 2.1 % off fp32.

Accuracy of the shipped weights: the six metrics within 0.53 % of fp32 over the 228 test frames
(on the bench's 24 of them int8 0.63 %, bf16 0.16 %); on the transparent mask of 12 test frames the
depth differs from fp32 by 4–9 mm on average, p99 15–41 mm. Where the network predicts beyond about
1.4 m (far background at the top of the 0.3–1.5 m range) activations exceed the calibrated ranges
and single pixels can be off by up to 0.45 m. docs/cpu.md has the figures.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import json
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from transcg.gated_dfnet import GatedHeightDFNet
from transcg.model import DFNet
from transcg.weights_io import paper_weights_path

#: Suffix of a weights file's int8 calibration: ``dfnet.safetensors`` -> ``dfnet.int8.json``.
CALIBRATION_SUFFIX = ".int8.json"
#: ``format`` field of a calibration JSON.
CALIBRATION_FORMAT = "transcg-dfnet-int8-calibration"
CALIBRATION_VERSION = 1


class Int8CalibrationError(ValueError):
    """A calibration file that cannot be read or does not fit the network it is applied to."""


@dataclass(frozen=True)
class Int8Config:
    """How the int8 network is quantised (stored in every calibration file).

    Attributes:
        engine: torch's quantized engine; "onednn" (its AVX2 kernels are faster than fbgemm's,
            which the "x86" engine would take on a CPU without AVX512-VNNI).
        weight_bits: bits of the symmetric per-channel weights (7: no int16 saturation without VNNI).
        fp32_modules: DFNet module names kept in fp32 ("head.1": the last 1×1 conv, metres out).
    """

    engine: str = "onednn"
    weight_bits: int = 7
    fp32_modules: tuple[str, ...] = ("head.1",)

    def to_dict(self) -> dict:
        return {"engine": self.engine, "weight_bits": self.weight_bits, "fp32_modules": list(self.fp32_modules)}

    @classmethod
    def from_dict(cls, d: dict) -> Int8Config:
        return cls(engine=str(d["engine"]), weight_bits=int(d["weight_bits"]),
                   fp32_modules=tuple(str(m) for m in d["fp32_modules"]))


@contextlib.contextmanager
def quantized_engine(engine: str):
    """Set ``torch.backends.quantized.engine`` for the block (weights are packed for it), then restore."""
    before = torch.backends.quantized.engine
    torch.backends.quantized.engine = engine
    try:
        yield
    finally:
        torch.backends.quantized.engine = before


# --- the float network that is traced -------------------------------------------------------------------------


def _shuffle_ijc(x: torch.Tensor) -> torch.Tensor:
    """PixelShuffle(2) of (B, 4C, h, w) whose channels are ordered (i, j, c): (B, C, 2h, 2w).

    On an NHWC tensor (every int8 map here) it is one permute-copy of contiguous C-byte rows; it
    uses only view ops and a copy, which quantized tensors support."""
    n, c4, h, w = x.shape
    c = c4 // 4
    y = x.permute(0, 2, 3, 1).reshape(n, h, w, 2, 2, c).permute(0, 1, 3, 2, 4, 5)
    return y.reshape(n, 2 * h, 2 * w, c).permute(0, 3, 1, 2)


class _ShuffleIJC(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _shuffle_ijc(x)


def _ijc_order(channels: int) -> torch.Tensor:
    """Output channel order (i, j, c) for a PixelShuffle(2) producer whose channels are (c, i, j)."""
    return torch.arange(channels).reshape(channels // 4, 4).t().reshape(-1)


def float_network(model: DFNet) -> nn.Module:
    """A copy of ``model`` ready to trace (eval mode): each DUC's conv and BatchNorm channels
    reordered (i, j, c) and its PixelShuffle replaced by :class:`_ShuffleIJC`. ``prepare_fx`` then
    folds every BatchNorm into its convolution and fuses each conv + ReLU."""
    net = copy.deepcopy(model).cpu().float().eval()
    for block in net.up:
        conv, bn = block.duc[0][0], block.duc[0][1]
        order = _ijc_order(conv.out_channels)
        for tensor in (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var):
            if tensor is not None:
                tensor.data = tensor.data[order].clone()
        block.duc[1] = _ShuffleIJC()
    return net


class _Traceable(nn.Module):
    """DFNet's ``_forward_padded`` without its layout branch, for ``torch.fx``: rgb (B,3,H,W),
    depth (B,1,H,W), sides multiples of 16 -> (B,1,H,W)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.stem, self.down, self.skip, self.bottleneck = net.stem, net.down, net.skip, net.bottleneck
        self.up, self.head = net.up, net.head

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        # Each block gets its own resized depth (nearest by 2^-level: DFNet's repeated halving,
        # exactly). With one shared pyramid FX could not give every block's concatenation a single
        # scale (the same depth node would join several blocks), and the cats would requantise.
        at = lambda level: F.interpolate(depth, scale_factor=0.5**level, mode="nearest")  # noqa: E731
        h = self.stem(torch.cat([rgb, depth], dim=1))
        skips = []
        for level in range(3):
            skips.append(self.skip[level](h, at(level + 1)))
            h = self.down[level](h, at(level + 1))
        h = self.bottleneck(h, at(4))
        h = self.up[0](h, at(4))
        for level in range(1, 4):
            h = self.up[level](torch.cat([h, skips[3 - level]], dim=1), at(4 - level))
        return self.head(h)


def _qconfig_mapping(config: Int8Config):
    from torch.ao.quantization import HistogramObserver, PerChannelMinMaxObserver, QConfig, QConfigMapping

    top = 2 ** (config.weight_bits - 1)
    qconfig = QConfig(activation=HistogramObserver.with_args(reduce_range=False),
                      weight=PerChannelMinMaxObserver.with_args(dtype=torch.qint8, qscheme=torch.per_channel_symmetric,
                                                                quant_min=-top, quant_max=top - 1))
    mapping = QConfigMapping().set_global(qconfig)
    mapping.set_object_type(F.interpolate, None)  # the depth pyramid stays fp32 until it joins a block
    for name in config.fp32_modules:
        mapping.set_module_name(name, None)
    return mapping


def prepare(model: DFNet, config: Int8Config = Int8Config()) -> torch.fx.GraphModule:
    """The traced, fused DFNet of ``model`` with an observer on every int8 activation (``prepare_fx``)."""
    from torch.ao.quantization.quantize_fx import prepare_fx

    example = (torch.zeros(1, 3, 32, 32), torch.zeros(1, 1, 32, 32))
    traceable = _Traceable(float_network(model)).eval()
    with warnings.catch_warnings():  # torch.ao announces its own deprecation in favour of torch.export
        warnings.simplefilter("ignore")
        return prepare_fx(traceable, _qconfig_mapping(config), example)


def _observer_groups(prepared: torch.fx.GraphModule) -> dict[str, list[str]]:
    """First name -> all names of each observer module. FX makes a cat's inputs and output share one
    observer by registering the same module under several names."""
    from torch.ao.quantization.observer import ObserverBase

    groups: dict[int, list[str]] = {}
    for name, module in prepared.named_modules(remove_duplicate=False):
        if isinstance(module, ObserverBase):
            groups.setdefault(id(module), []).append(name)
    return {names[0]: names for names in groups.values()}


def _observed_nodes(prepared: torch.fx.GraphModule) -> dict[str, list[str]]:
    """Observer group (first name) -> the graph nodes whose outputs it observes."""
    group_of = {name: first for first, names in _observer_groups(prepared).items() for name in names}
    seen: dict[str, list[str]] = {first: [] for first in set(group_of.values())}
    for node in prepared.graph.nodes:
        if node.op == "call_module" and node.target in group_of:
            seen[group_of[node.target]].append(node.args[0].name)
    return {k: sorted(v) for k, v in seen.items()}


# --- calibration: activation scales measured on frames, saved beside the weights ---------------------------------


def quantised_part(model: nn.Module) -> DFNet:
    """The DFNet that int8 runs: ``model`` itself, or a ``GatedHeightDFNet``'s backbone. The
    variant's table plane, gate and height stay fp32, as does every network's last convolution."""
    return model.backbone if isinstance(model, GatedHeightDFNet) else model


def weights_fingerprint(model: nn.Module) -> str:
    """sha256 (hex) of ``model``'s state dict: names, dtypes, shapes and bytes (CPU)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class Int8Calibration:
    """The int8 activation scales of one set of DFNet weights.

    Attributes:
        fingerprint: :func:`weights_fingerprint` of the weights they were measured with.
        scales: observer name -> (scale, zero_point) of uint8 activations (value = scale · (q − zp)).
        observes: observer name -> the graph nodes it observes (checked when applied).
        config: the :class:`Int8Config` the graph was built with.
        info: free-form provenance (frames, data root, measured metric differences).
    """

    fingerprint: str
    scales: dict[str, tuple[float, int]]
    observes: dict[str, list[str]]
    config: Int8Config = Int8Config()
    info: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "torch": torch.__version__,
                "weights_sha256": self.fingerprint, "config": self.config.to_dict(), "info": self.info,
                "observers": {name: {"scale": s, "zero_point": z, "observes": self.observes[name]}
                              for name, (s, z) in self.scales.items()}}

    def save(self, path) -> Path:
        from transcg.io import atomic_write_json

        return atomic_write_json(path, self.to_json())

    @classmethod
    def load(cls, path) -> Int8Calibration:
        """Read a calibration JSON; :class:`Int8CalibrationError` naming ``path`` if it is not one."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            if d.get("format") != CALIBRATION_FORMAT or d.get("version") != CALIBRATION_VERSION:
                raise ValueError(f"format {d.get('format')!r} version {d.get('version')!r}")
            observers = d["observers"]
            return cls(fingerprint=str(d["weights_sha256"]),
                       scales={k: (float(v["scale"]), int(v["zero_point"])) for k, v in observers.items()},
                       observes={k: list(v["observes"]) for k, v in observers.items()},
                       config=Int8Config.from_dict(d["config"]), info=dict(d.get("info", {})))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise Int8CalibrationError(f"{path} is not a DFNet int8 calibration ({CALIBRATION_FORMAT} "
                                       f"v{CALIBRATION_VERSION}): {err}") from None


def calibrate(model: DFNet, frames, config: Int8Config = Int8Config(), info: dict | None = None) -> Int8Calibration:
    """Measure the activation scales of ``model`` on ``frames``: an iterable of (rgb (1,3,H,W) in
    [0,1], depth (1,H,W) or (1,1,H,W) metres) at sides that are multiples of 16 (320×240 for the
    working size); a handful of representative frames is enough (the script uses 16). A
    ``GatedHeightDFNet`` is calibrated on its backbone (:func:`quantised_part`)."""
    variant = model if isinstance(model, GatedHeightDFNet) else None
    model = quantised_part(model)
    prepared = prepare(model, config)
    count = 0
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for rgb, depth in frames:
            depth = depth.float().reshape(depth.shape[0], *depth.shape[-2:])
            if variant is not None and variant.settings.backbone_input == "height":  # what its backbone reads
                depth = variant.backbone_input(depth, variant.table_frame(depth, None, None))
            prepared(rgb.float(), depth[:, None])
            count += 1
    if not count:
        raise ValueError("calibrate needs at least one frame")
    return calibration_of(prepared, model, config, dict(info or {}, frames=count))


def calibration_of(prepared: torch.fx.GraphModule, model: DFNet, config: Int8Config = Int8Config(),
                   info: dict | None = None) -> Int8Calibration:
    """The :class:`Int8Calibration` of ``prepared`` (:func:`prepare` of ``model`` with ``config``)
    once its observers have seen the calibration frames."""
    scales = {}
    for name in _observer_groups(prepared):
        scale, zero_point = prepared.get_submodule(name).calculate_qparams()
        scales[name] = (float(scale), int(zero_point))
    return Int8Calibration(weights_fingerprint(model), scales, _observed_nodes(prepared), config, dict(info or {}))


def synthetic_frames(n: int = 4, width: int = 320, height: int = 240, seed: int = 7_000):
    """``n`` packaged synthetic table-top frames (:func:`transcg.benchmark.synthetic_batch`) as
    (rgb (1,3,H,W), depth (1,H,W)) pairs: the calibration of weights that have none of their own."""
    from transcg.benchmark import synthetic_batch

    batch = synthetic_batch(n, width, height, seed=seed)
    return [(batch["rgb"][i:i + 1], batch["depth"][i:i + 1]) for i in range(n)]


def packaged_calibration_path() -> Path:
    """``transcg/weights/dfnet_paper.int8.json``: the calibration of the packaged DFNet (the
    paper's architecture; the shipped default is a variant, which runs fp32)."""
    return calibration_path(paper_weights_path())


def calibration_path(weights_path) -> Path:
    """Where the calibration of a weights file lives: same folder and stem, :data:`CALIBRATION_SUFFIX`."""
    weights_path = Path(weights_path)
    return weights_path.with_name(weights_path.stem + CALIBRATION_SUFFIX)


def find_calibration(model: DFNet, weights_path=None) -> Int8Calibration | None:
    """The calibration of ``model``'s weights: beside ``weights_path``, the packaged one, or one that
    :func:`auto_calibrate` cached in :func:`user_cache_dir`, whichever has ``model``'s fingerprint;
    None if none does (or none exists). A cached file that cannot be read counts as absent. A
    variant's calibration is its backbone's (:func:`quantised_part`)."""
    model = quantised_part(model)
    candidates = ([calibration_path(weights_path)] if weights_path is not None else []) + [packaged_calibration_path()]
    fingerprint = None
    for path in candidates:
        if not path.is_file():
            continue
        calibration = Int8Calibration.load(path)
        fingerprint = fingerprint or weights_fingerprint(model)
        if calibration.fingerprint == fingerprint:
            return calibration
    fingerprint = fingerprint or weights_fingerprint(model)
    cached = _cached_path(fingerprint)
    try:
        calibration = Int8Calibration.load(cached) if cached.is_file() else None
    except Int8CalibrationError:
        return None
    return calibration if calibration is not None and calibration.fingerprint == fingerprint else None


# --- the int8 network -------------------------------------------------------------------------------------------


def _apply(prepared: torch.fx.GraphModule, calibration: Int8Calibration) -> None:
    """Replace every observer of ``prepared`` by one that reports the calibration's fixed scale."""
    from torch.ao.quantization.observer import FixedQParamsObserver

    groups = _observer_groups(prepared)
    if _observed_nodes(prepared) != calibration.observes or set(groups) != set(calibration.scales):
        raise Int8CalibrationError(
            f"the calibration's {len(calibration.scales)} activation scales do not fit this network's "
            f"{len(groups)} int8 activations (another DFNet size, Int8Config or torch version; torch "
            f"{torch.__version__} here); run scripts/calibrate_int8.py again")
    for first, names in groups.items():
        scale, zero_point = calibration.scales[first]
        fixed = FixedQParamsObserver(scale, zero_point, dtype=torch.quint8, quant_min=0, quant_max=255)
        for name in names:
            setattr(prepared, name, fixed)


class Int8DFNet(nn.Module):
    """An eval-only int8 DFNet (CPU): same interface as :class:`transcg.model.DFNet` (rgb (B,3,H,W)
    in [0,1], depth (B,H,W) or (B,1,H,W) metres -> (B,H,W) float32 metres, any size; it runs DFNet's
    own ``forward`` for validation and padding). Call it under ``torch.inference_mode()``.

    Built by :func:`build_int8_dfnet`; ``calibration`` is what its scales came from.
    """

    dtype = torch.float32
    forward = DFNet.forward  # validation, padding to multiples of 16 and cropping; calls _forward_padded

    def __init__(self, graph: torch.fx.GraphModule, calibration: Int8Calibration, residual: bool = False):
        super().__init__()
        self.graph = graph
        self.calibration = calibration
        self.residual = residual  # DFNet.forward adds the input depth (float32)

    def _forward_padded(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """rgb (B,3,H,W), depth (B,1,H,W), sides multiples of 16 -> (B,1,H,W) float32."""
        return self.graph(rgb.float().contiguous(), depth.float().contiguous())


def build_int8_dfnet(model: DFNet, calibration: Int8Calibration | None = None, weights_path=None) -> nn.Module:
    """The int8 network of ``model`` (not modified): an :class:`Int8DFNet`, or for a
    ``GatedHeightDFNet`` a copy whose backbone is one (its own ``forward``, plane and gate in fp32).

    ``calibration``: its activation scales; None: :func:`find_calibration` (beside ``weights_path``
    or packaged), else measured now on :func:`synthetic_frames` with a RuntimeWarning (slower to
    build, and less accurate than scales from real frames).

    Raises:
        Int8CalibrationError: ``calibration`` belongs to other weights or does not fit the graph.
    """
    from torch.ao.quantization.quantize_fx import convert_fx

    if isinstance(model, GatedHeightDFNet):
        variant = copy.deepcopy(model).cpu().float().eval()
        variant.backbone = build_int8_dfnet(model.backbone, calibration, weights_path)
        return variant
    model = copy.deepcopy(model).cpu().float().eval()
    if calibration is None:
        calibration = find_calibration(model, weights_path)
    if calibration is None:
        warnings.warn("these DFNet weights have no int8 calibration; calibrating on synthetic frames "
                      "(run scripts/calibrate_int8.py for scales from real frames)", RuntimeWarning, stacklevel=2)
        calibration = calibrate(model, synthetic_frames(), info={"data": "transcg.int8.synthetic_frames"})
    elif calibration.fingerprint != weights_fingerprint(model):
        raise Int8CalibrationError("the int8 calibration belongs to other weights (fingerprint "
                                   f"{calibration.fingerprint[:12]}…, these {weights_fingerprint(model)[:12]}…)")
    with quantized_engine(calibration.config.engine), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prepared = prepare(model, calibration.config)
        _apply(prepared, calibration)
        graph = convert_fx(prepared)
    return Int8DFNet(graph, dataclasses.replace(calibration), residual=model.residual).eval()


# --- int8 for any weights: calibrate on held-out frames, check against fp32, cache beside the weights ----------

#: The packaged held-out frames (``scripts/export_heldout_sample.py``): scenes none of the project's
#: weights were trained on, at the working size; what uncalibrated weights are calibrated and checked on.
HELDOUT_SAMPLE = "dfnet_heldout.npz"
#: int8 is kept for auto-calibrated weights only if its six metrics stay this close to fp32's
#: (:func:`transcg.benchmark.max_relative_metric_diff`; the bar of docs/cpu.md).
AUTO_TOLERANCE = 0.01
#: Environment variable naming the folder for calibrations that cannot be written beside their weights.
CACHE_ENV = "TRANSCG_CACHE_DIR"


def heldout_sample_path() -> Path:
    """``transcg/weights/dfnet_heldout.npz``: the packaged held-out sample."""
    return Path(str(resources.files("transcg"))) / "weights" / HELDOUT_SAMPLE


def heldout_batch(path=None) -> dict:
    """The held-out sample as a batch dict like :func:`transcg.benchmark.synthetic_batch`'s: rgb
    (N,3,H,W) float in [0,1], depth and depth_gt (N,H,W) float32 metres (0 = missing), mask (N,H,W)
    bool (transparent ∩ valid ground truth: the metrics' pixels)."""
    import numpy as np

    with np.load(path or heldout_sample_path()) as f:
        scale = float(f["depth_scale"])  # stored as uint16 depth · scale
        return {"rgb": torch.from_numpy(f["rgb"]).permute(0, 3, 1, 2).float() / 255,
                "depth": torch.from_numpy(f["depth"].astype(np.float32) / scale),
                "depth_gt": torch.from_numpy(f["depth_gt"].astype(np.float32) / scale),
                "mask": torch.from_numpy(f["mask"].astype(bool))}


def user_cache_dir() -> Path:
    """Where calibrations go when the weights' folder is read-only: ``$TRANSCG_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/transcg/int8``, else ``~/.cache/transcg/int8``."""
    import os

    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "transcg" / "int8"


def _cached_path(fingerprint: str) -> Path:
    return user_cache_dir() / f"{fingerprint}{CALIBRATION_SUFFIX}"


def check_failed(calibration: Int8Calibration) -> bool:
    """True when ``calibration`` records a comparison with fp32 that missed by more than
    :data:`AUTO_TOLERANCE`: :func:`auto_calibrate`'s ``auto_check``, or the test-split comparison
    of ``scripts/calibrate_int8.py`` (``test_comparison``). ``precision="auto"`` then runs fp32."""
    check = calibration.info.get("auto_check")
    if check:
        return not check.get("passed", False)
    comparison = calibration.info.get("test_comparison") or {}
    return comparison.get("max_relative_metric_diff", 0.0) > AUTO_TOLERANCE


def int8_check(model: DFNet, net: nn.Module, batch: dict) -> dict:
    """The six metrics of fp32 (``model`` itself, eager) and of ``net`` on ``batch``, and their largest
    relative difference (:func:`transcg.benchmark.max_relative_metric_diff`)."""
    from transcg.benchmark import max_relative_metric_diff, metrics_of

    reference, _ = metrics_of(model, batch)
    metrics, _ = metrics_of(net, batch)
    return {"fp32": reference, "int8": metrics, "max_relative_metric_diff": max_relative_metric_diff(metrics, reference)}


def _save_beside_or_cached(calibration: Int8Calibration, weights_path) -> Path | None:
    """Write ``calibration`` to ``<stem>.int8.json`` beside the weights, else (read-only folder, no
    path) to :func:`user_cache_dir`; None with a warning when neither can be written."""
    targets = ([calibration_path(weights_path)] if weights_path is not None else []) + [_cached_path(calibration.fingerprint)]
    for target in targets:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            return calibration.save(target)
        except OSError:
            continue
    warnings.warn(f"could not write the int8 calibration to {' or '.join(map(str, targets))}; it is kept in memory "
                  "only and measured again next time", RuntimeWarning, stacklevel=3)
    return None


def auto_calibrate(model: DFNet, weights_path=None, frames=None, check_batch: dict | None = None) -> Int8Calibration:
    """Calibrate weights that have no int8 calibration, check int8 against fp32, cache the result.

    ``frames``: (rgb (1,3,H,W), depth (1,H,W)) pairs to calibrate on (the user's own); None: the
    packaged held-out sample (:func:`heldout_batch`). ``check_batch``: where int8's six metrics are
    compared with fp32's (default the held-out sample). The calibration's ``info["auto_check"]``
    records the comparison and whether it passed (:data:`AUTO_TOLERANCE`); it is written beside the
    weights (``<stem>.int8.json``) or, where that folder is read-only, in :func:`user_cache_dir`, so
    that the next start finds it (:func:`find_calibration`) instead of measuring again.
    """
    import logging
    import time

    model = copy.deepcopy(model).cpu().float().eval()
    start = time.perf_counter()
    batch = check_batch if check_batch is not None else heldout_batch()
    if frames is None:
        frames, data = [(batch["rgb"][i:i + 1], batch["depth"][i:i + 1]) for i in range(len(batch["rgb"]))], HELDOUT_SAMPLE
    else:
        frames, data = list(frames), "frames passed by the caller"
    calibration = calibrate(model, frames, info={"data": data})
    with torch.inference_mode():
        check = int8_check(model, build_int8_dfnet(model, calibration), batch)
    check.update(passed=check["max_relative_metric_diff"] <= AUTO_TOLERANCE, frames=len(batch["rgb"]),
                 tolerance=AUTO_TOLERANCE, seconds=round(time.perf_counter() - start, 1))
    calibration.info["auto_check"] = check
    where = _save_beside_or_cached(calibration, weights_path)
    logging.getLogger(__name__).info("int8 calibration of these DFNet weights: %.2f %% off fp32 on %d held-out "
                                     "frames (%s), %.0f s; saved to %s", 100 * check["max_relative_metric_diff"],
                                     check["frames"], "kept" if check["passed"] else "not used", check["seconds"], where)
    return calibration
