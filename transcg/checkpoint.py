"""Resumable training checkpoints, written atomically.

Layout under a run's ``out_dir``::

    checkpoints/epoch_0007/model.safetensors   model weights (+ model.json: the config beside them)
    checkpoints/epoch_0007/state.pt            optimizer, scheduler, epoch, RNG states, best metric
    checkpoints/last.json                      {"epoch": 7, "path": "epoch_0007"}: the newest complete one

A checkpoint folder is written under a temporary name and renamed into place, then ``last.json``
is replaced atomically, so an interruption at any moment leaves the previous checkpoint usable.
``state.pt`` holds only tensors and plain Python values and is loaded with ``weights_only=True``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch

from transcg.io import atomic_write_text
from transcg.weights_io import load_dfnet, save_weights

CHECKPOINT_DIR = "checkpoints"
POINTER = "last.json"


def rng_state() -> dict:
    """The torch CPU (and CUDA, if any) random states as tensors."""
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore states saved by :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(out_dir, epoch: int, model, optimizer, scheduler, extra: dict, keep: int = 2) -> Path:
    """Write the checkpoint after ``epoch`` (0-based, completed); keep the newest ``keep`` ones.

    ``extra``: plain JSON-like values (best metric, config dict, ...) stored in ``state.pt``.
    """
    root = Path(out_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    name = f"epoch_{epoch:04d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_weights(model, tmp / "model.safetensors", metadata={"epoch": epoch})
    state = {"epoch": epoch, "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "rng": rng_state(), "extra": extra}
    torch.save(state, tmp / "state.pt")
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    atomic_write_text(root / POINTER, json.dumps({"epoch": epoch, "path": name}))
    for old in sorted(root.glob("epoch_*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out_dir) -> Path | None:
    """The newest complete checkpoint folder of a run, or None."""
    pointer = Path(out_dir) / CHECKPOINT_DIR / POINTER
    if not pointer.is_file():
        return None
    path = pointer.parent / json.loads(pointer.read_text())["path"]
    return path if (path / "state.pt").is_file() else None


def load_checkpoint(path, model, optimizer, scheduler, map_location="cpu") -> dict:
    """Load a checkpoint folder into ``model``, ``optimizer`` and ``scheduler`` (in place, as torch
    does) and restore the RNG states; returns the state dict (``epoch``, ``extra``)."""
    path = Path(path)
    weights = load_dfnet(path / "model.safetensors")
    model.load_state_dict(weights.state_dict())
    state = torch.load(path / "state.pt", map_location=map_location, weights_only=True)
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    set_rng_state(state["rng"])
    return state
