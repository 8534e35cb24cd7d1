"""Atomic file writes shared by every writer in the project.

Each helper writes to a temporary file in the destination folder and renames it into place, so
an interrupted job leaves either the old file or the new one, never half of one. The file gets the
mode a plain ``open()`` would give it (0666 minus the umask), not ``mkstemp``'s private 0600, so
that a dataset written to shared storage (or by Ray workers) is readable by the lab.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np


def _current_umask() -> int:
    """This process's umask, read without changing it where Linux allows (thread-safe)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: the classic read-by-setting, restored at once
    os.umask(mask)
    return mask


def _new_file_mode() -> int:
    return 0o666 & ~_current_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, else removed.

    For libraries that write by file name (``safetensors.torch.save_file``, ``np.savez``,
    ``trimesh.Trimesh.export``): ``with atomic_path(p) as tmp: save_file(tensors, tmp)``.
    ``suffix`` keeps an extension some writers need (``np.savez`` appends ``.npz`` otherwise).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _new_file_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | os.PathLike, obj, indent: int | None = 2) -> Path:
    """Serialise ``obj`` as JSON and write it atomically."""
    return atomic_write_bytes(path, (json.dumps(obj, indent=indent) + "\n").encode())


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Save ``array`` in ``.npy`` format atomically."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write a PNG atomically.

    Args:
        image: H×W (uint8 or uint16) or H×W×3 uint8 in RGB order (converted to OpenCV's BGR here).
    """
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"OpenCV could not encode a PNG for {path} (dtype {image.dtype}, shape {image.shape})")
    return atomic_write_bytes(path, encoded.tobytes())


# ---- reading weights ---------------------------------------------------------------------------

class WeightsFileError(ValueError):
    """A weights file that is not a readable safetensors file, or holds weights that do not fit."""


def read_safetensors(path) -> tuple[dict, dict]:
    """(tensors, metadata) of a ``.safetensors`` file, on the CPU.

    Raises FileNotFoundError for a missing file and WeightsFileError, naming the path, for anything
    that is not a complete safetensors file (text, a truncated download, a pickled ``.pth``, which
    is never unpickled here).
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    metadata = read_safetensors_header(path)
    try:
        return load_file(str(path), device="cpu"), metadata
    except SafetensorError as err:
        raise WeightsFileError(f"{path} is not a valid safetensors weights file: {err}") from None


def read_safetensors_header(path) -> dict:
    """The string metadata of a ``.safetensors`` file's header, without reading its tensors.

    Raises as :func:`read_safetensors`.
    """
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "weights file not found", str(path))
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except SafetensorError as err:
        hint = " (a PyTorch pickle: convert it first)" if _looks_pickled(path) else ""
        raise WeightsFileError(f"{path} is not a valid safetensors weights file{hint}: {err}") from None


def _looks_pickled(path: Path) -> bool:
    with open(path, "rb") as f:
        head = f.read(4)
    return head[:2] == b"\x80\x02" or head[:2] == b"PK"  # protocol-2 pickle, or torch.save's zip
