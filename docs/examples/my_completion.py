"""An example depth-completion plug-in: your own torch network in Table V and Table II, with one flag.

    python scripts/grasp_trials.py --depth inpaint,docs/examples/my_completion.py:make_completion
    python scripts/grasp_trials.py --paper --depth docs/examples/my_completion.py:make_completion
    python scripts/eval_dfnet.py --data-root data/sim --depth docs/examples/my_completion.py:make_completion
    python scripts/grasp_trials.py --depth "docs/examples/my_completion.py:make_completion,weights=runs/mine.safetensors"

What a plug-in is (docs/trials.md#your-own-depth-completion): a factory, here
:func:`make_completion`, that returns an object with ``name`` (the row label), ``config`` (a
JSON-ready dict recorded with every run) and ``complete(rgb, depth_m, K) -> depth_m``:
``rgb`` H×W×3 uint8, ``depth_m`` H×W float32 metres (0 = no measurement), ``K`` 3×3 pixels in;
H×W float32 metres out, 0 where you have no depth, never NaN (``transcg.completion``).

This one wraps a small torch module, :class:`TinyRefiner`, that corrects the OpenCV-inpainted
depth from the RGB-D image at 320×240, and loads its weights from a ``safetensors`` file (never a
pickle). The weights shipped beside it, ``my_refiner.safetensors``, are an *untrained*
initialisation whose last layer is zero: the correction is 0 and the row reproduces ``inpaint``.
Replace them with your checkpoint:

    python docs/examples/my_completion.py from-checkpoint runs/mine/epoch_10.pt runs/mine.safetensors
    python docs/examples/my_completion.py init runs/fresh.safetensors    # a new zero-correction file

A plug-in never sees the simulator's ground truth; whatever it raises during a trial becomes a
``plugin_error`` attempt (``--on-plugin-error continue|stop``) naming it, not a lost run.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file

from grasping.depth_sources import inpaint_depth  # the project's own baseline as the network's input

WEIGHTS = Path(__file__).with_name("my_refiner.safetensors")
WORK_SIZE = (320, 240)  # (width, height) the network runs at


class TinyRefiner(torch.nn.Module):
    """(B, 4, H, W) RGB/255 and inpainted depth (m) -> (B, 1, H, W) depth correction (m)."""

    def __init__(self, width: int = 8):
        super().__init__()
        self.body = torch.nn.Sequential(torch.nn.Conv2d(4, width, 3, padding=1), torch.nn.ReLU(),
                                        torch.nn.Conv2d(width, width, 3, padding=1), torch.nn.ReLU())
        self.head = torch.nn.Conv2d(width, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))


def init_weights(path, seed: int = 0) -> Path:
    """Write a fresh :class:`TinyRefiner` whose head is zero (the correction starts at 0)."""
    torch.manual_seed(seed)
    model = TinyRefiner()
    torch.nn.init.zeros_(model.head.weight)
    torch.nn.init.zeros_(model.head.bias)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    return Path(path)


def from_checkpoint(checkpoint, path) -> Path:
    """Convert a torch checkpoint (a state dict, or a dict holding one under ``"model"``) to safetensors."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)  # no pickle code runs
    state = state.get("model", state)
    TinyRefiner().load_state_dict(state, strict=True)  # fails here, not in a trial, if it is not this network
    save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    return Path(path)


class MyCompletion:
    """The plug-in object: :class:`TinyRefiner` on top of inpainting (``transcg.completion.DepthCompletion``)."""

    name = "my-refiner"

    def __init__(self, weights=WEIGHTS, device: str = "cpu"):
        weights = Path(weights)
        self.device = torch.device(device)
        self.model = TinyRefiner()
        self.model.load_state_dict(load_file(str(weights)), strict=True)
        self.model.to(self.device).eval()
        digest = hashlib.sha256(weights.read_bytes()).hexdigest()[:16]
        self.config = {"weights": weights.name, "sha256": digest, "work_size": list(WORK_SIZE), "base": "inpaint"}

    def complete(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        h, w = depth_m.shape
        base = inpaint_depth(depth_m)  # H×W metres, holes filled
        small = [cv2.resize(a, WORK_SIZE, interpolation=cv2.INTER_AREA) for a in (rgb, base)]
        x = np.concatenate([small[0].astype(np.float32) / 255.0, small[1][..., None]], axis=2)
        with torch.inference_mode():
            t = torch.from_numpy(x.transpose(2, 0, 1)[None]).to(self.device)  # 1×4×240×320
            correction = self.model(t)[0, 0].float().cpu().numpy()  # 240×320 metres
        out = base + cv2.resize(correction, (w, h), interpolation=cv2.INTER_LINEAR)
        return np.where(base > 0, np.maximum(out, 0.0), 0.0).astype(np.float32)


def make_completion(weights=None, device: str = "cpu") -> MyCompletion:
    """The factory ``--depth docs/examples/my_completion.py:make_completion`` calls (``weights=PATH``
    in the spec picks another file; the trials' ``--device`` arrives as ``device``)."""
    return MyCompletion(WEIGHTS if weights is None else weights, device)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="make weights for the example plug-in")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("init", help="a fresh zero-correction weights file").add_argument("out")
    conv = sub.add_parser("from-checkpoint", help="a torch checkpoint (.pt) to safetensors")
    conv.add_argument("checkpoint")
    conv.add_argument("out")
    args = p.parse_args(argv)
    out = init_weights(args.out) if args.command == "init" else from_checkpoint(args.checkpoint, args.out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
