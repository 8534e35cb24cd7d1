"""A DFNet training run's ``log.csv``: one row per epoch (epoch, lr, train losses, eval metrics, time_s).

Written by :func:`transcg.train.train` after every epoch and read back on resume and by
``scripts/ship_dfnet.py`` (docs/dfnet.md), without importing the trainer.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from transcg.io import atomic_write_text


def write_log(out_dir: Path, rows: list[dict]) -> None:
    """Rewrite ``log.csv`` atomically with ``rows`` (one per epoch)."""
    keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "epoch", k))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out_dir / "log.csv", buffer.getvalue())


def read_log(out_dir) -> list[dict]:
    """The rows of a run's ``log.csv`` (values as ints, else floats, where they parse; empty cells stay ""), [] if none."""
    path = Path(out_dir) / "log.csv"
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _parse(value: str):
    try:
        return int(value)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            return value

