"""The Dr.Jit side of the sensors' ray tracer and of the grid render: numpy ↔ Dr.Jit transfers,
frozen kernels, and their release with the scene they were made on.

Two costs dominated a D435 capture that the ray counts do not explain (docs/rendering.md#d435-capture-time):

* **recompilation**: Dr.Jit compiles a kernel anew (about 0.1 s of LLVM each) when anything in its
  code changes, and it compiles into the code the alignment of every numpy buffer it reads in place
  and the offsets of components packed into one buffer. Hence: every numpy column reaches Dr.Jit
  as its own 64-byte-aligned copy (:func:`aligned`), and results come back one component at a time
  (:func:`channels`).
* **tracing**: each Mitsuba call over the scene's shapes or BSDFs records a virtual call through
  every instance and generates its kernel's code again, about 15 ms per call whatever the number
  of rays, seventeen calls per capture. :func:`kernels` wraps them in ``dr.freeze``: the first call
  records the kernels, later calls on the same scene object (any number of rays) replay them. The replayed kernels are the recorded ones, so the results are the same bits.

The frozen functions take and return Dr.Jit values; the transfer helpers convert.
"""

from __future__ import annotations

from collections import OrderedDict
from types import SimpleNamespace

import numpy as np

#: Recordings kept per frozen function of one scene (least recently used dropped): one per
#: transport mode and input layout (1-3 are in use).
FREEZE_LIMIT = 8
#: Calls on fewer lanes run unfrozen. A frozen function records anew whenever the set of its inputs
#: of equal width changes, and a few rays (1, 6, 72, 564 were seen) often share their width with
#: one of the scene's buffers; such calls are cheap to trace anyway.
FREEZE_MIN_WIDTH = 4096


def aligned(x: np.ndarray, dtype=np.float32, align: int = 64) -> np.ndarray:
    """A contiguous copy of the 1-D array ``x`` as ``dtype``, starting on an ``align``-byte boundary.

    Dr.Jit reads numpy memory in place and compiles aligned or unaligned loads by the address it
    gets, so arrays at random alignments gave up to 2^inputs variants of one kernel.
    """
    dtype = np.dtype(dtype)
    buf = np.empty(len(x) + align // dtype.itemsize, dtype)
    start = (-buf.ctypes.data % align) // dtype.itemsize
    out = buf[start:start + len(x)]
    out[:] = x
    return out


def dr_float(mi, x: np.ndarray):
    """(N,) numpy → ``mi.Float`` (float32) from an aligned contiguous copy."""
    return mi.Float(aligned(x))


def dr_index(mi, idx: np.ndarray):
    """(N,) non-negative integers → ``mi.UInt32`` from an aligned contiguous copy."""
    return mi.UInt32(aligned(idx, np.uint32))


def to_dr_points(mi, a: np.ndarray, cls=None):
    """(N, 3) numpy → ``mi.Point3f`` (or ``cls``, e.g. ``mi.Vector3f``) from three separate aligned
    float32 columns.

    Why separate columns: slices of one buffer are read by Dr.Jit with their offsets (N, 2N)
    compiled into the kernel as constants, a new LLVM kernel for every new number of rays.
    """
    a = np.asarray(a)
    return (cls or mi.Point3f)(*(dr_float(mi, a[:, i]) for i in range(3)))


def channels(x) -> np.ndarray:
    """A Dr.Jit vector or colour of N lanes → (k, N) float64, one component at a time.

    Why not ``np.asarray(x)``: that packs the components into one (k·N) buffer in a kernel with the
    offsets N, 2N compiled in as constants.
    """
    import drjit as dr

    dr.eval(x)
    return np.stack([np.asarray(x[i], dtype=np.float64) for i in range(len(x))])


def to_numpy3(x) -> np.ndarray:
    """A Dr.Jit 3-vector of N lanes → (N, 3) float64."""
    return channels(x).T.reshape(-1, 3)


def gather_lanes(mi, si, idx: np.ndarray):
    """The surface interactions of the lanes ``idx`` (numpy integers) of ``si``."""
    import drjit as dr

    return dr.gather(mi.SurfaceInteraction3f, si, dr_index(mi, idx))


_KERNELS: OrderedDict = OrderedDict()
#: Scenes whose recordings are kept (least recently used dropped), as the renderer keeps two.
KEEP_SCENES = 2


def kernels(mi, scene) -> SimpleNamespace:
    """The tracer's frozen Dr.Jit functions on ``scene`` (an ``mi.Scene``), built once per scene.

    A recording holds the scene it was made on: its kernels call that scene's ray tracer and its
    BSDF and shape instances. Replayed on another scene of the same layout, it traced the old one
    (a freed scene: garbage). The recordings are therefore kept per scene object, with a reference
    to the scene, so that no other scene can take its place.

    Attributes of the returned namespace:
        trace(o, d) -> (si, flags): the surface interaction of rays ``o + t·d`` (``Point3f``,
            ``Vector3f``) and the hit BSDF's flags (``UInt32``; 0 where nothing was hit).
        classify(o, d) -> (valid, flags): only whether and what the rays hit (a preliminary
            intersection: no surface interaction is computed).
        albedo(si) -> Color3f: diffuse reflectance of the hit BSDFs at ``si``.
        sample(si, u, importance) -> (wo_r, wo_t, w_r, w_t, eta_t): the hit BSDFs sampled at ``si``
            with the 2-D sample ``u`` for their reflection (``sample1 = 0``) and transmission
            (``sample1 = 0.999999``) lobes: world-frame directions, weights and the transmitted
            ray's relative IOR; ``importance`` (bool) picks the transport mode.

    ``albedo`` and ``sample`` take interactions already gathered to the lanes they need
    (:func:`gather_lanes`): inputs of one width replay one recording, where an interaction of
    width N beside M indices recorded anew whenever M happened to equal N.
    """
    key = (mi.variant(), id(scene))
    if key in _KERNELS:
        _KERNELS.move_to_end(key)
        return _KERNELS[key][1]
    _KERNELS[key] = (scene, _build(mi, scene))
    while len(_KERNELS) > KEEP_SCENES:
        _KERNELS.popitem(last=False)
    return _KERNELS[key][1]


def release_scene(scene) -> None:
    """Drop the recordings kept for ``scene`` (an ``mi.Scene`` its owner is freeing): they hold
    a reference to it, which would keep its shapes and BSDFs numbered in Dr.Jit's registry."""
    for key in [k for k, (kept, _) in _KERNELS.items() if kept is scene]:
        del _KERNELS[key]


def _build(mi, scene) -> SimpleNamespace:
    import drjit as dr

    def trace(o, d):
        si = scene.ray_intersect(mi.Ray3f(o, d))
        return si, si.bsdf().flags()

    def classify(o, d):
        pi = scene.ray_intersect_preliminary(mi.Ray3f(o, d))
        return pi.is_valid(), pi.shape.bsdf().flags()

    def albedo(si):
        return si.bsdf().eval_diffuse_reflectance(si)

    def sample(si, u, importance):
        bsdf = si.bsdf()
        ctx = mi.BSDFContext(mi.TransportMode.Importance if importance else mi.TransportMode.Radiance)
        bs_r, w_r = bsdf.sample(ctx, si, mi.Float(0.0), u)
        bs_t, w_t = bsdf.sample(ctx, si, mi.Float(0.999999), u)
        return si.to_world(bs_r.wo), si.to_world(bs_t.wo), w_r, w_t, bs_t.eta

    fns = {"trace": trace, "classify": classify, "albedo": albedo, "sample": sample}
    # In a scene without shapes every output is a constant, and a replay returns it at the width
    # it was recorded with: such a scene runs unfrozen.
    freeze = len(scene.shapes()) > 0
    return SimpleNamespace(**{name: _Frozen(fn, dr, freeze) for name, fn in fns.items()})


class _Frozen:
    """``fn`` frozen (``dr.freeze``) for inputs of at least :data:`FREEZE_MIN_WIDTH` lanes, plain
    below (and always plain with ``freeze=False``)."""

    def __init__(self, fn, dr, freeze: bool = True):
        self.plain, self.frozen, self._dr, self._freeze = fn, dr.freeze(fn, limit=FREEZE_LIMIT), dr, freeze

    def __call__(self, *args):
        if self._freeze and self._dr.width(args[0]) >= FREEZE_MIN_WIDTH:
            return self.frozen(*args)
        out = self.plain(*args)
        self._dr.eval(out)  # as a frozen function's outputs are: one kernel, not one per later read
        return out
