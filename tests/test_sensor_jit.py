"""The sensors' Dr.Jit side (sim.jit): no recompilation per capture, frozen kernels that
give the plain kernels' bits and never replay one scene's recording on another."""

from __future__ import annotations

import numpy as np
import pytest

from sim.mitsuba_setup import ensure_variant
from sim import jit
from sim.sensors import ActiveStereoSensor, StereoConfig, tracing
from sim.sensors import demo_scenes as ds
from transcg.geometry import D435


@pytest.fixture(scope="module")
def mi():
    return ensure_variant()


def _scene(box_y: float):
    """A glass ball before a wall, and a box at ``box_y``: scenes of one layout, different geometry."""
    return ds.load(wall=ds.wall(1.1), ball=ds.sphere((0.6, -0.05, 0.0), 0.08, ds.glass()),
                   block=ds.box((0.7, box_y, 0.05), (0.05, 0.05, 0.05)))


def _rays(n: int = 20_000):
    """Rays from the origin towards a disc around the ball: about half glass, half diffuse."""
    rng = np.random.default_rng(0)
    r, a = 0.15 * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    target = np.stack([np.full(n, 0.6), -0.05 + r * np.cos(a), r * np.sin(a)], axis=1)
    return np.zeros((n, 3)), target / np.linalg.norm(target, axis=1, keepdims=True)


def _hits(scene, importance: bool) -> dict:
    o, d = _rays()
    h = tracing.intersect(scene, o, d, np.random.default_rng(1), importance=importance, albedo=not importance)
    return {k: np.asarray(v) for k, v in vars(h).items()}


def _plain(monkeypatch, scene, importance: bool) -> dict:
    with monkeypatch.context() as m:
        m.setattr(jit, "FREEZE_MIN_WIDTH", 1 << 40)
        return _hits(scene, importance)


def _assert_same(a: dict, b: dict):
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k


def test_channels_read_components_without_a_kernel(mi):
    """Packing a colour into one numpy buffer compiled a kernel with N and 2N in its code (one
    per new N); component by component, evaluated arrays are read as they are."""
    import drjit as dr

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        for n in (1000, 1001, 1537):
            x = np.arange(3 * n, dtype=np.float32).reshape(3, n)
            c = mi.Color3f(*(mi.Float(jit.aligned(row)) for row in x))
            dr.eval(c)
            dr.kernel_history_clear()
            out = jit.channels(c)
            assert [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT] == []
            np.testing.assert_array_equal(out, x)
            np.testing.assert_array_equal(jit.to_numpy3(c), x.T)


def test_frozen_kernels_match_plain_ones_scene_by_scene(mi, monkeypatch):
    """Frozen and plain intersections give the same bits; a recording made on one scene is not
    replayed on another scene of the same layout (that traced the first scene)."""
    a, b = _scene(0.25), _scene(0.1)
    o, d = _rays()
    assert (tracing.intersect(a, o, d).kind == tracing.DIELECTRIC).sum() > jit.FREEZE_MIN_WIDTH
    assert (tracing.intersect(a, o, d).kind == tracing.DIFFUSE).sum() > jit.FREEZE_MIN_WIDTH
    for importance in (False, True):
        frozen = [_hits(s, importance) for s in (a, b, a)]
        plain_a, plain_b = _plain(monkeypatch, a, importance), _plain(monkeypatch, b, importance)
        assert plain_a["t"].tobytes() != plain_b["t"].tobytes()  # the box moved into some rays
        _assert_same(frozen[0], plain_a)
        _assert_same(frozen[1], plain_b)
        _assert_same(frozen[2], plain_a)


def test_surface_kind_is_the_intersections_kind(mi):
    scene = _scene(0.25)
    o, d = _rays()
    np.testing.assert_array_equal(tracing.surface_kind(scene, o, d), tracing.intersect(scene, o, d).kind)
    assert tracing.surface_kind(scene, o[:0], d[:0]).shape == (0,)


def test_second_capture_compiles_no_kernel(mi):
    """The D435 capture's kernels are compiled once: a second capture (new seed, so new ray
    counts at every bounce) finds every kernel in Dr.Jit's cache."""
    import drjit as dr

    sensor = ActiveStereoSensor(StereoConfig(ir_size=(320, 180), references=False))
    scene, size = ds.bench_scene(), (320, 180)
    K = D435.scaled_K(*size)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        sensor.capture(scene, ds.T_WORLD_CAM, K, size, seed=0)
        dr.kernel_history_clear()
        sensor.capture(scene, ds.T_WORLD_CAM, K, size, seed=1)
        jit_kernels = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    assert jit_kernels and not [k for k in jit_kernels if not k["cache_hit"]]
