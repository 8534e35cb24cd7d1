"""The trials' depth sources as ``transcg.completion.DepthCompletion`` objects, built from a spec.

A *spec* names a source on the command line and in the tables:

- ``raw``: the sensor's depth as captured; ``inpaint``: OpenCV Telea inpainting of its holes;
  ``dfnet``: the shipped completion network (``transcg.infer.DepthCompleter`` on the packaged
  default weights, or ``--dfnet-weights``); ``dfnet_paper``: the exact DFNet of the paper on its
  packaged weights (``transcg.infer.paper_weights_path``); ``gt``: the simulator's exact depth;
- ``degraded:key=value,...``: the exact depth with controlled errors (``grasping.degraded``),
  e.g. ``degraded:bias=0.02,noise=0.01``.

:func:`build_completion` turns a spec into a source, :class:`FrameDepth` calls one on a device
``Frame`` (handing oracles the ground truth from ``frame.extras``, and no other source) and
validates its output. :func:`split_depth_list` splits a comma list of specs whose degraded specs
contain commas themselves. :func:`cloud_phantom_fraction` and :func:`glass_rmse` are the figures
every trial records about the depth the planner saw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grasping.degraded import DegradedDepth, is_degraded_spec, parse_degraded
from grasping.device_protocols import Frame
from transcg.completion import GroundTruth, needs_ground_truth, run_completion
from transcg.phantoms import PHANTOM_MARGIN_M, is_phantom
from transcg.plugins import is_plugin_spec, load_plugin

#: The named depth sources (a degraded oracle is a spec, see the module docstring).
DEPTH_SOURCES = ("raw", "dfnet", "dfnet_paper", "gt", "inpaint")
INPAINT_UNITS_PER_M = 4000.0  # inpainting works on uint16 depth in 0.25 mm steps (up to 16 m)


class MissingWeightsError(FileNotFoundError):
    """A depth source or detector needs weights that are not there (the message says how to train)."""


class RawDepth:
    """The sensor's depth as captured."""

    name, config = "raw", {}

    def complete(self, rgb, depth_m, K) -> np.ndarray:
        return np.asarray(depth_m, dtype=np.float32)


class InpaintDepth:
    """OpenCV Telea inpainting of the missing pixels (:func:`inpaint_depth`), a classical baseline."""

    name = "inpaint"

    def __init__(self, radius_px: int = 5):
        self.radius_px = int(radius_px)
        self.config = {"method": "cv2.INPAINT_TELEA", "radius_px": self.radius_px}

    def complete(self, rgb, depth_m, K) -> np.ndarray:
        return inpaint_depth(depth_m, self.radius_px)


class GroundTruthDepth:
    """The simulator's exact depth (an oracle; not available on the real robot)."""

    name, config, uses_ground_truth = "gt", {}, True

    def complete(self, rgb, depth_m, K, truth: GroundTruth) -> np.ndarray:
        return np.asarray(truth.depth_m, dtype=np.float32)


def inpaint_depth(depth_m: np.ndarray, radius_px: int = 5) -> np.ndarray:
    """Fill the missing (0) pixels of a depth map with OpenCV's Telea inpainting.

    Args:
        depth_m: H×W float32 metres, 0 = missing.
    Returns:
        H×W float32 metres; valid pixels unchanged, holes filled from their border.
    """
    import cv2

    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth_m must be H×W, got shape {depth.shape}")
    holes = (depth <= 0) | ~np.isfinite(depth)
    if not holes.any() or holes.all():
        return np.where(holes, 0.0, depth).astype(np.float32)
    # uint16 in 0.25 mm units: cv2.inpaint's float32 path returns garbage (negative and spurious
    # values) in the OpenCV build we use, its 16-bit path is correct.
    units = np.clip(np.where(holes, 0.0, depth) * INPAINT_UNITS_PER_M, 0, 65535).round().astype(np.uint16)
    filled = cv2.inpaint(units, holes.astype(np.uint8), radius_px, cv2.INPAINT_TELEA)
    return np.where(holes, filled.astype(np.float32) / INPAINT_UNITS_PER_M, depth).astype(np.float32)


def check_depth_spec(spec: str) -> str:
    """``spec`` itself when it names a depth source, else ValueError naming the choices."""
    if spec in DEPTH_SOURCES:
        return spec
    if is_degraded_spec(spec):
        parse_degraded(spec)  # raises with the bad key
        return spec
    if is_plugin_spec(spec):  # a user's network (transcg.plugins); loaded by build_completion
        return spec
    raise ValueError(f"depth source must be one of {DEPTH_SOURCES}, 'degraded:key=value,...' "
                     f"(grasping.degraded) or a plug-in MODULE:FACTORY (transcg.plugins), got {spec!r}")


def spec_uses_ground_truth(spec: str) -> bool:
    """Whether the source ``spec`` names is an oracle (needs simulated ground truth)."""
    return spec == "gt" or is_degraded_spec(spec)


def spec_uses_sensor(spec: str) -> bool:
    """Whether the source ``spec`` names reads the sensor's raw depth (else the camera can skip
    the sensor model: the ground-truth sources see the same thing whatever the sensor)."""
    return not spec_uses_ground_truth(spec)


def spec_uses_rgb(spec: str) -> bool:
    """Whether the source ``spec`` names may look at the RGB (any source but the four that do not:
    raw, inpaint, gt and the degraded oracles; a user's plug-in is assumed to)."""
    return spec not in ("raw", "inpaint", "gt") and not is_degraded_spec(spec)


def spec_rgb_grid(spec: str) -> tuple[int, int] | None:
    """The (width, height) grid at which the source ``spec`` reads the RGB, through a
    nearest-neighbour resize (the DFNet sources: ``transcg.infer.WORKING_SIZE``); ``None`` for a
    source that may read every pixel (a user's plug-in) or reads none."""
    from transcg.infer import WORKING_SIZE

    return tuple(WORKING_SIZE) if spec in ("dfnet", "dfnet_paper") else None


def split_depth_list(text: str) -> tuple[str, ...]:
    """``"raw,degraded:bias=0.02,noise=0.01,gt"`` -> ``("raw", "degraded:bias=0.02,noise=0.01", "gt")``:
    a comma-separated item of the form ``key=value`` continues the spec before it."""
    specs: list[str] = []
    for item in (p.strip() for p in str(text).split(",")):
        if not item:
            continue
        if "=" in item and ":" not in item and specs:
            specs[-1] += "," + item
        else:
            specs.append(item)
    return tuple(specs)


def build_completion(spec: str, dfnet_weights=None, device: str | None = None):
    """The ``transcg.completion.DepthCompletion`` that ``spec`` names (a plug-in is loaded and
    checked by ``transcg.plugins.load_plugin``); ``device``: torch device of DFNet and plug-ins
    (``None``: CUDA when available, else CPU, for DFNet; the plug-in's own default).

    Raises:
        ValueError: an unknown spec; ``transcg.plugins.PluginError`` for a plug-in that cannot
            load or fails its check. MissingWeightsError: ``dfnet`` without weights (names the
            training script).
    """
    check_depth_spec(spec)
    if is_plugin_spec(spec) and not is_degraded_spec(spec):
        return load_plugin(spec, device=device)
    if spec == "raw":
        return RawDepth()
    if spec == "inpaint":
        return InpaintDepth()
    if spec == "gt":
        return GroundTruthDepth()
    if spec == "dfnet":
        return _depth_completer(dfnet_weights, device)
    if spec == "dfnet_paper":
        from transcg.infer import paper_weights_path

        return _depth_completer(paper_weights_path(), device, name="dfnet_paper")
    return DegradedDepth(parse_degraded(spec))


def _depth_completer(weights, device=None, name: str = "dfnet"):
    from transcg.infer import DepthCompleter, default_weights_path

    path = Path(weights) if weights is not None else default_weights_path()
    if not path.is_file():
        raise MissingWeightsError(
            f"--depth dfnet needs DFNet weights, but {path} does not exist. Train them with "
            f"`python scripts/train_dfnet.py --data-root <TransCG root> --out runs/dfnet` and copy "
            f"runs/dfnet/best.safetensors to {default_weights_path()} (or pass --dfnet-weights PATH); "
            f"meanwhile use --depth inpaint, raw or gt")
    return DepthCompleter(weights=str(path), device=device, name=name)


class FrameDepth:
    """``frame -> H×W float32 depth (metres)`` through a ``DepthCompletion``.

    An oracle gets ``GroundTruth(frame.extras["depth_gt"], frame.extras["mask"], seed)``; any other
    source only ``(frame.rgb, frame.depth_m, frame.K)``. The output is validated
    (``transcg.completion.check_completion_output``).
    """

    def __init__(self, completion):
        self.completion = completion
        self.name = completion.name

    def __call__(self, frame: Frame, seed: int = 0) -> np.ndarray:
        truth = None
        if needs_ground_truth(self.completion):
            if "depth_gt" not in frame.extras:
                raise ValueError(f"depth source {self.name!r} needs ground-truth depth in frame.extras['depth_gt'] "
                                 f"(simulation only); use raw, inpaint or dfnet on the real robot")
            mask = frame.extras.get("mask")
            truth = GroundTruth(np.asarray(frame.extras["depth_gt"], dtype=np.float32),
                                None if mask is None else np.asarray(mask) > 0, int(seed) % (1 << 32))
        return run_completion(self.completion, frame.rgb, frame.depth_m, frame.K, truth)


def cloud_phantom_fraction(depth_m: np.ndarray, depth_gt: np.ndarray, index: np.ndarray,
                           margin_m: float = PHANTOM_MARGIN_M, region: np.ndarray | None = None) -> float | None:
    """Share of a cloud's points lying more than ``margin_m`` in front of the true surface.

    Args:
        depth_m: H×W the depth the cloud was made from; depth_gt: H×W the exact depth (metres).
        index: (N,) flat pixel index of each cloud point (``depth_to_cloud(..., return_indices=True)``).
        region: H×W bool, or None: count only the phantoms on these pixels (still over the whole
            cloud), e.g. off the transparent mask, where the sensor saw the true surface and a
            phantom is geometry the completion invented; the shares of a region and of its
            complement add up to the share of all.
    Returns:
        the fraction over the points whose pixel has a true surface, ``None`` when there is none.
    """
    d = np.asarray(depth_m, dtype=np.float64).reshape(-1)[index]
    g = np.asarray(depth_gt, dtype=np.float64).reshape(-1)[index]
    seen = g > 0
    if not seen.any():
        return None
    phantom = is_phantom(d, g, margin_m)
    if region is not None:
        phantom &= np.asarray(region, dtype=bool).reshape(-1)[index]
    return float(np.mean(phantom[seen]))


def glass_rmse(depth_m: np.ndarray, depth_gt: np.ndarray, mask: np.ndarray) -> float | None:
    """RMSE (metres) of ``depth_m`` against the exact depth on the transparent mask, as
    ``transcg.metrics`` (and Table II) compute it: missing pixels count as depth 0. ``None`` when
    the mask holds no true surface."""
    sel = (np.asarray(mask) > 0) & (np.asarray(depth_gt) > 0)
    if not sel.any():
        return None
    err = np.asarray(depth_m, dtype=np.float64)[sel] - np.asarray(depth_gt, dtype=np.float64)[sel]
    return float(np.sqrt(np.mean(err * err)))
