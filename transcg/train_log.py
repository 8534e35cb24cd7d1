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



def training_lineage(weights, renamed: dict | None = None, max_stages: int = 16, run_dir=None) -> list[dict]:
    """The training stages that led to a weights file, oldest first, for a model card.

    A run's weights (``best``/``last.safetensors`` or a copy) record their ``train_config`` and
    epoch; a run started with ``init_weights`` continues the weights it names. Each stage is
    ``{"weights", "run", "chosen_epoch", "epochs", "optimizer_steps", "wall_hours", "init_weights"}``
    counted from the run's ``log.csv`` up to the chosen epoch (later epochs belong to another
    branch). The chain ends at weights without a run: a packaged file with a model card gives a
    last stage ``{"weights", "card_training"}`` (its card's totals), other weights
    ``{"weights", "untrained": True}`` (e.g. a random start).

    Args:
        weights: the ``.safetensors`` file at the end of the chain.
        renamed: ``{recorded path: path now}`` for weights moved since a run recorded them.
        run_dir: where the run of ``weights`` itself is now, if not at its recorded ``out_dir``.
    Raises:
        ValueError: a chain longer than ``max_stages`` (a loop), an ``init_weights`` file that is
            gone, or a run whose ``log.csv`` is.
    """
    from transcg.weights_io import weights_config  # weights_io imports torch: only when asked

    renamed = {str(k): str(v) for k, v in (renamed or {}).items()}
    stages, path = [], Path(weights)
    while True:
        if len(stages) >= max_stages:
            raise ValueError(f"training lineage of {weights} is longer than {max_stages} stages (a loop?)")
        if not path.is_file():
            raise ValueError(f"training lineage of {weights}: {path} does not exist (moved? pass it as renamed)")
        meta = weights_config(path).get("metadata", {})
        if "train_config" not in meta:
            card = meta.get("card", {}).get("training")
            stages.append({"weights": str(path), "card_training": card} if card else {"weights": str(path), "untrained": True})
            break
        config, epoch = meta["train_config"], int(meta["epoch"])
        run = Path(run_dir) if run_dir is not None and not stages else Path(config["out_dir"])
        rows = [r for r in read_log(run) if int(r["epoch"]) <= epoch]
        if not rows:  # counted as 0 epochs, the card's totals would be silently short
            raise ValueError(f"training lineage of {weights}: {path} comes from the run {run}, whose "
                             f"log.csv is gone or has no epoch up to {epoch}; its steps and hours cannot be counted")
        init = config.get("init_weights") or None
        stages.append({"weights": str(path), "run": str(run), "chosen_epoch": epoch, "epochs": len(rows),
                       "optimizer_steps": sum(int(r.get("steps") or 0) for r in rows),
                       "wall_hours": round(sum(float(r.get("time_s") or 0) for r in rows) / 3600, 2),
                       "init_weights": init})
        if init is None:
            break
        path = Path(renamed.get(init, init))
    return stages[::-1]


def lineage_totals(stages: list[dict]) -> dict:
    """Epochs, optimizer steps and wall hours summed over :func:`training_lineage`'s stages.

    A packaged start counts what its card says it cost: the card's ``total`` where it has one (a
    network shipped from a chain of runs, ``scripts/ship_dfnet.py``), else its ``epochs_run``,
    ``optimizer_steps`` and ``wall_hours`` (a network trained in one run). The card's own figures
    besides ``total`` are those of its last run only.
    """
    totals = {"epochs": 0, "optimizer_steps": 0, "wall_hours": 0.0}
    for stage in stages:
        card = stage.get("card_training")
        if card is None:
            figures = stage
        else:
            figures = card.get("total") or {**card, "epochs": card.get("epochs_run")}
        for key in totals:
            totals[key] += figures.get(key) or 0
    totals["wall_hours"] = round(totals["wall_hours"], 2)
    return totals
