"""The official TransCG DFNet checkpoint as our weights: key mapping, safe reading, conversion.

The official code (``models/DFNet.py``, ``dense.py``, ``duc.py``) saves ``torch.save({"epoch": …,
"model_state_dict": model.state_dict(), …})``. Its network is ours with other names:

    official                                ours
    first.{0,1}                             stem.{0,1}
    dense{n}s_conv1 / dense{n}s / _conv2    skip.{n-1}.conv_in / .dense / .conv_out     n = 1…3
    dense{n}_conv1  / dense{n}  / _conv2    down.{n-1}.conv_in / .dense / .conv_out     n = 1…3
    dense4_conv1    / dense4    / _conv2    bottleneck.conv_in / .dense / .conv_out
    updense{n}_conv / updense{n}            up.{n-1}.conv_in / .dense                   n = 1…4
    updense{n}_duc.layer.{0,1}              up.{n-1}.duc.0.{0,1}
    final.{0,1} / final.3                   head.0.{0,1} / head.1
    <block>.layers.{i}.{0,1,3,4}            <block>.layers.{i}.{0.0, 0.1, 1.0, 1.1}
                                            (1×1 conv, BN, 3×3 conv, BN; the ReLUs hold no state)

Conversion reads the file with ``torch.load(weights_only=True)`` (never unpickling code), checks
that every tensor is used and every shape matches, and writes our safetensors with a config JSON
whose ``metadata.input_convention`` is ``"official"`` (:mod:`transcg.convention`), so that
:class:`transcg.infer.DepthCompleter` and ``scripts/eval_dfnet.py`` feed the network the way the
official inference does.
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import torch

from transcg.convention import InputConvention
from transcg.model import DFNet
from transcg.weights_io import save_weights

#: Prefix DataParallel adds to every key of a wrapped model's state dict.
DATA_PARALLEL_PREFIX = "module."
#: Our dense layer's (sub-block, module) → the index in the official dense layer's Sequential.
_DENSE_INDEX = {("0", "0"): "0", ("0", "1"): "1", ("1", "0"): "3", ("1", "1"): "4"}
_DENSE_KEY = re.compile(r"^(.*\.dense\.layers\.\d+)\.([01])\.([01])\.(.+)$")


class OfficialCheckpointError(ValueError):
    """An official checkpoint cannot be read safely or does not hold a DFNet that fits ours."""


def _block_prefixes() -> list[tuple[str, str]]:
    """(our module prefix, official module prefix) for every block of DFNet."""
    pairs = [("stem.", "first."), ("head.0.", "final."), ("head.1.", "final.3.")]
    parts = (("conv_in", "_conv1"), ("dense", ""), ("conv_out", "_conv2"))
    for n in range(3):
        for ours, official in (("skip", f"dense{n + 1}s"), ("down", f"dense{n + 1}")):
            pairs += [(f"{ours}.{n}.{a}.", f"{official}{b}.") for a, b in parts]
    pairs += [(f"bottleneck.{a}.", f"dense4{b}.") for a, b in parts]
    for n in range(4):
        pairs += [(f"up.{n}.conv_in.", f"updense{n + 1}_conv."), (f"up.{n}.dense.", f"updense{n + 1}."),
                  (f"up.{n}.duc.0.", f"updense{n + 1}_duc.layer.")]
    return pairs


def official_key(our_key: str) -> str:
    """The official state-dict key of one of our DFNet keys (e.g. ``skip.0.conv_in.0.weight`` →
    ``dense1s_conv1.0.weight``). Raises KeyError for a key DFNet does not have."""
    match = _DENSE_KEY.match(our_key)
    if match:
        head, sub, module, rest = match.groups()
        our_key = f"{head}.{_DENSE_INDEX[(sub, module)]}.{rest}"
    for ours, official in _block_prefixes():
        if our_key.startswith(ours):
            return official + our_key[len(ours):]
    raise KeyError(f"{our_key!r} is not a DFNet state-dict key")


def to_official_state_dict(model: DFNet) -> dict[str, torch.Tensor]:
    """``model``'s state dict under the official key names (what the official code would save)."""
    return {official_key(k): v.detach().cpu().clone() for k, v in model.state_dict().items()}


def _strip_data_parallel(state: dict) -> dict:
    if state and all(k.startswith(DATA_PARALLEL_PREFIX) for k in state):
        return {k[len(DATA_PARALLEL_PREFIX):]: v for k, v in state.items()}
    return state


def _unpickling_error(path: Path, err: Exception) -> OfficialCheckpointError:
    """Why ``torch.load(weights_only=True)`` refused ``path``, in one line."""
    match = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
    if match:  # a class or function: only full unpickling (arbitrary code) could rebuild it
        return OfficialCheckpointError(
            f"{path} holds {match.group(1)}, which only pickle can rebuild; refusing to unpickle it "
            f"(the official checkpoint is a plain dict of tensors and numbers)")
    reason = re.search(r"WeightsUnpickler error:\s*(.+?)\n\n", str(err), re.S)
    return OfficialCheckpointError(
        f"{path} is not a torch checkpoint that loads with weights_only=True"
        f"{': ' + ' '.join(reason.group(1).split()) if reason else ''}")


def read_official_checkpoint(path) -> tuple[dict[str, torch.Tensor], dict]:
    """The model state (official key names) and the other plain entries (e.g. ``epoch``) of an
    official checkpoint, read with ``weights_only=True``.

    Raises FileNotFoundError for a missing file and :class:`OfficialCheckpointError` for a file
    that needs pickle to load, is not a torch checkpoint, or has no ``model_state_dict`` of tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"official DFNet checkpoint not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise _unpickling_error(path, err) from err
    except (RuntimeError, EOFError, ValueError, OSError) as err:
        raise OfficialCheckpointError(f"{path} is not a torch checkpoint: {err}") from err
    if not isinstance(obj, dict) or "model_state_dict" not in obj:
        found = sorted(map(str, obj)) if isinstance(obj, dict) else type(obj).__name__
        raise OfficialCheckpointError(f"{path}: expected a dict with 'model_state_dict' (the official layout), found {found}")
    state = obj["model_state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise OfficialCheckpointError(f"{path}: 'model_state_dict' must map names to tensors")
    info = {k: v for k, v in obj.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
    return _strip_data_parallel(dict(state)), info


def _model_config(state: dict, source: str) -> dict:
    """hidden, num_layers and growth of the official network that produced ``state``."""
    needed = ("first.0.weight", "dense1.layers.0.3.weight")
    missing = [k for k in needed if k not in state]
    if missing:
        raise OfficialCheckpointError(f"{source}: not an official DFNet state dict, missing keys {missing}")
    layers = {int(m.group(1)) for k in state if (m := re.match(r"^dense1\.layers\.(\d+)\.0\.weight$", k))}
    return {"hidden": int(state["first.0.weight"].shape[0]), "num_layers": len(layers),
            "growth": int(state["dense1.layers.0.3.weight"].shape[0])}


def _check_keys_and_shapes(state: dict, expected: dict, source: str) -> None:
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or unexpected:
        raise OfficialCheckpointError(
            f"{source}: the official state dict does not match DFNet: missing keys {missing}, "
            f"unexpected keys {unexpected}")
    wrong = [f"{k}: checkpoint {tuple(state[k].shape)}, DFNet {tuple(v.shape)}"
             for k, v in expected.items() if tuple(state[k].shape) != tuple(v.shape)]
    if wrong:
        raise OfficialCheckpointError(f"{source}: shapes differ from DFNet: " + "; ".join(wrong))


def official_to_dfnet(state: dict[str, torch.Tensor], source: str = "checkpoint") -> DFNet:
    """A DFNet (eval mode) holding an official state dict; every tensor used, every shape checked."""
    model = DFNet(**_model_config(state, source))
    ours = model.state_dict()
    names = {official_key(k): k for k in ours}
    _check_keys_and_shapes(state, {o: ours[k] for o, k in names.items()}, source)
    model.load_state_dict({names[o]: t.to(ours[names[o]].dtype) for o, t in state.items()}, strict=True)
    return model.eval()


def load_official_dfnet(path) -> tuple[DFNet, dict]:
    """A DFNet from an official checkpoint file and the checkpoint's plain entries (``epoch``)."""
    state, info = read_official_checkpoint(path)
    return official_to_dfnet(state, str(path)), info


def convert_official_checkpoint(checkpoint, out, convention: InputConvention | None = None) -> DFNet:
    """Convert an official checkpoint to our safetensors at ``out`` (+ config JSON beside it).

    The JSON's ``metadata`` records the source file, its epoch and ``input_convention``
    (default: the official inference's, :class:`InputConvention` ``kind="official"``).
    """
    convention = convention or InputConvention(kind="official")
    model, info = load_official_dfnet(checkpoint)
    metadata = {"source": "TransCG official checkpoint", "source_file": Path(checkpoint).name,
                "input_convention": convention.to_dict(), **({"epoch": info["epoch"]} if "epoch" in info else {})}
    save_weights(model, out, metadata=metadata)
    return model
