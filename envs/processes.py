"""Run independent jobs in spawned processes that share the cores (Table V's experiments, the
completion sweep's points, the oracle per object)."""

from __future__ import annotations

import contextlib
import gc
import sys


def in_processes(fn, jobs: list[tuple], workers: int, desc: str | None = None) -> list:
    """``[fn(*args) for args in jobs]``, in ``workers`` spawned processes when ``workers`` > 1.

    Jobs are started in list order (put the longest first, so that the processes end together) and
    each process runs one torch thread, so that the processes share the cores instead of
    oversubscribing them. Spawned, not forked: EGL contexts, Mitsuba's JIT and OpenMP pools do not
    survive a fork. ``desc``: show a progress bar of finished jobs with this label.
    """
    if workers <= 1 or len(jobs) <= 1:
        return [fn(*args) for args in jobs]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context, initializer=_one_torch_thread) as pool:
        futures = [pool.submit(fn, *args) for args in jobs]
        with tqdm(total=len(futures), desc=desc, unit="job", disable=desc is None, file=sys.stderr) as bar:
            for _ in as_completed(futures):
                bar.update(1)
        return [f.result() for f in futures]


def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)


def freeze_heap() -> None:
    """Collect the garbage, then move every object alive now out of the cyclic collector's sight
    (``gc.freeze``) until :func:`thaw_heap`.

    Why: a trials process holds about 400 000 long-lived objects (torch's modules and the int8
    DFNet's FX graph among them), and every full collection walks them all: 0.22 s each on an AMD
    EPYC, one per new scene state in the renderer (``sim.render.Renderer.mitsuba_scene``) besides
    the interpreter's own. Frozen, a collection walks only what was made since (0.04 s). Objects
    freed by their reference count still go at once; only reference cycles among the frozen wait
    for the thaw.
    """
    gc.collect()
    gc.freeze()


def thaw_heap() -> None:
    """Undo :func:`freeze_heap`: the frozen objects are collectable again."""
    gc.unfreeze()


@contextlib.contextmanager
def frozen_heap():
    """:func:`freeze_heap` for the block (a run's set-up done, its loop to come), then
    :func:`thaw_heap`; inside a block already frozen it does nothing."""
    if gc.get_freeze_count():
        yield
        return
    freeze_heap()
    try:
        yield
    finally:
        thaw_heap()
