"""A user's depth-completion network as a plug-in: ``--depth MODULE:FACTORY[,key=value,...]``.

``MODULE`` is a dotted module on ``sys.path`` (``mylab.nets``) or the path of a ``.py`` file
(``docs/examples/my_completion.py``); ``FACTORY`` is a callable in it that returns an object
following ``transcg.completion.DepthCompletion`` (``name``, ``config``,
``complete(rgb, depth_m, K) -> depth_m``). ``key=value`` pairs are the factory's keyword arguments
(a value that parses as JSON, such as ``0.5``, ``true`` or ``null``, is passed as that; anything
else as a string), e.g. ``--depth docs/examples/my_completion.py:make_completion,weights=net.safetensors``.
A factory with a ``device`` parameter also gets the run's ``--device`` unless the spec sets it.

:func:`load_plugin` imports the module, calls the factory, checks what it returned and runs it
once on a synthetic table-top frame, so that a plug-in that cannot work fails before a trial
starts, with a :class:`PluginError` (a ``ValueError``: the scripts print it as one ``error:``
line) that names the plug-in and what was wrong: a missing module or factory, a factory that
raised, an object without ``complete``/``name``/``config``, an output of the wrong type, shape or
units, NaN. The returned :class:`PluginCompletion` names the plug-in in every later failure too:
whatever goes wrong inside the plug-in during a run raises :class:`PluginFailure`, which the trial
protocol records as a ``plugin_error`` attempt (``grasping.trials``).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import re
import sys
from pathlib import Path

import numpy as np

from transcg.completion import CompletionOutputError, DepthCompletion, check_completion_output
from transcg.geometry import D435

#: ``MODULE:FACTORY`` with optional ``,key=value`` pairs; MODULE has no colon, FACTORY is an identifier.
_SPEC = re.compile(r"^(?P<module>[^:,=]+):(?P<factory>[A-Za-z_][A-Za-z0-9_]*)(?P<kwargs>(,[^,=]+=[^,]*)*)$")
#: The synthetic frame a plug-in is checked on (width, height): the trials' camera size.
PROBE_SIZE = (640, 360)
PROBE_DEPTH_M = 0.7


class PluginError(ValueError):
    """A depth-completion plug-in could not be loaded or does not follow the protocol."""


class PluginFailure(PluginError):
    """A loaded plug-in raised, or returned a bad depth, while it was running (names the plug-in)."""


def is_plugin_spec(spec: str) -> bool:
    """Whether ``spec`` has the plug-in form ``MODULE:FACTORY[,key=value,...]`` (syntax only)."""
    return _SPEC.match(str(spec)) is not None


def parse_plugin_spec(spec: str) -> tuple[str, str, dict]:
    """``"pkg.mod:make,width=320,tag=a"`` -> ``("pkg.mod", "make", {"width": 320, "tag": "a"})``."""
    m = _SPEC.match(str(spec))
    if m is None:
        raise PluginError(f"plug-in spec {spec!r} must be MODULE:FACTORY[,key=value,...] (a dotted module or a .py "
                          f"file, then the factory's name), e.g. docs/examples/my_completion.py:make_completion")
    kwargs = {}
    for pair in filter(None, m["kwargs"].split(",")):
        key, value = pair.split("=", 1)
        try:
            kwargs[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            kwargs[key.strip()] = value
    return m["module"].strip(), m["factory"], kwargs


def _import(spec: str, module: str):
    """The plug-in's module: a ``.py`` path or a dotted name."""
    if module.endswith(".py") or "/" in module:
        path = Path(module).expanduser().resolve()
        if not path.is_file():
            raise PluginError(f"plug-in {spec!r}: no such file {path}")
        name = f"transcg_plugin_{re.sub(r'[^0-9A-Za-z_]', '_', path.stem)}"
        loader = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(loader)
        sys.modules[name] = mod  # dataclasses and pickling look the module up by name
        try:
            loader.loader.exec_module(mod)
        except Exception as err:
            sys.modules.pop(name, None)
            raise PluginError(f"plug-in {spec!r}: importing {path} raised {type(err).__name__}: {err}") from err
        return mod
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name and (module == err.name or module.startswith(err.name + ".")):
            raise PluginError(f"plug-in {spec!r}: no module named {module!r} on the Python path; install it, add "
                              f"its folder to PYTHONPATH, or give the path of its .py file") from None
        raise PluginError(f"plug-in {spec!r}: importing {module!r} failed: {err}") from err
    except Exception as err:
        raise PluginError(f"plug-in {spec!r}: importing {module!r} raised {type(err).__name__}: {err}") from err


def _accepts(fn, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == name or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def _check_object(spec: str, obj) -> None:
    """What the factory returned follows the protocol (attributes and their types)."""
    missing = [a for a in ("name", "config", "complete") if not hasattr(obj, a)]
    if missing or not isinstance(obj, DepthCompletion):
        raise PluginError(f"plug-in {spec!r}: the factory returned a {type(obj).__name__} without "
                          f"{', '.join(missing) or 'the protocol'}; expected an object with name (str), config (dict) "
                          f"and complete(rgb, depth_m, K) -> depth_m (transcg.completion.DepthCompletion)")
    if not callable(obj.complete):
        raise PluginError(f"plug-in {spec!r}: complete is not callable")
    if not isinstance(obj.name, str) or not obj.name.strip():
        raise PluginError(f"plug-in {spec!r}: name must be a non-empty str, got {obj.name!r}")
    if not isinstance(obj.config, dict):
        raise PluginError(f"plug-in {spec!r}: config must be a dict, got {type(obj.config).__name__}")
    try:
        json.dumps(obj.config)
    except (TypeError, ValueError) as err:
        raise PluginError(f"plug-in {spec!r}: config must be JSON-ready (it is recorded with every run): {err}") from None
    if getattr(obj, "uses_ground_truth", False):
        raise PluginError(f"plug-in {spec!r}: plug-ins are never given the simulator's ground truth "
                          f"(uses_ground_truth=True is for the project's oracles)")


class PluginCompletion:
    """A loaded plug-in (``DepthCompletion``): the user's object, named by its spec in every error.

    Attributes:
        spec: the ``--depth`` text it was loaded from; inner: the factory's object.
        name: the object's ``name``; config: its ``config`` plus ``{"plugin": spec}``.
    """

    uses_ground_truth = False

    def __init__(self, spec: str, inner):
        self.spec, self.inner = spec, inner
        self.name = str(inner.name)
        self.config = {"plugin": spec, **inner.config}

    def _where(self) -> str:
        return f"plug-in {self.spec!r} ({self.name})"

    def complete(self, rgb, depth_m, K) -> np.ndarray:
        """The plug-in's ``complete``, its output validated; any failure is a :class:`PluginFailure`."""
        try:
            out = self.inner.complete(rgb, depth_m, K)
        except Exception as err:  # whatever the user's code raises: the attempt is recorded, not the run lost
            raise PluginFailure(f"{self._where()} raised {type(err).__name__}: {err}") from err
        try:
            return check_completion_output(out, np.shape(depth_m), f"{self.name} ({self.spec})")
        except CompletionOutputError as err:
            raise PluginFailure(str(err)) from err


def probe_frame(size=PROBE_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A synthetic table-top frame ``(rgb H×W×3 uint8, depth_m H×W float32, K 3×3)``: a plane at
    :data:`PROBE_DEPTH_M` with a hole in the middle, the D435's intrinsics at ``size`` (w, h)."""
    w, h = (int(v) for v in size)
    rgb = np.full((h, w, 3), 128, np.uint8)
    depth = np.full((h, w), PROBE_DEPTH_M, np.float32)
    depth[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = 0.0
    return rgb, depth, D435.scaled_K(w, h)


def load_plugin(spec: str, device: str | None = None, probe: bool = True) -> PluginCompletion:
    """Load the plug-in ``spec`` names (see the module docstring) and check it.

    Args:
        spec: ``MODULE:FACTORY[,key=value,...]``.
        device: the run's torch device (``"cpu"``, ``"cuda"``), passed to a factory that takes
            ``device`` unless the spec sets it; ``None`` passes nothing.
        probe: run it once on :func:`probe_frame` and check the output.
    Raises:
        PluginError: naming the plug-in and what was wrong.
    """
    module, factory_name, kwargs = parse_plugin_spec(spec)
    mod = _import(spec, module)
    factory = getattr(mod, factory_name, None)
    if factory is None or not callable(factory):
        public = sorted(n for n, v in vars(mod).items() if callable(v) and not n.startswith("_"))
        raise PluginError(f"plug-in {spec!r}: {module!r} has no callable {factory_name!r} (it defines: "
                          f"{', '.join(public) or 'nothing callable'})")
    if device is not None and "device" not in kwargs and _accepts(factory, "device"):
        kwargs["device"] = device
    try:
        obj = factory(**kwargs)
    except Exception as err:
        raise PluginError(f"plug-in {spec!r}: {factory_name}({_kwargs_text(kwargs)}) raised "
                          f"{type(err).__name__}: {err}") from err
    _check_object(spec, obj)
    plugin = PluginCompletion(spec, obj)
    if probe:
        try:
            plugin.complete(*probe_frame())
        except PluginFailure as err:
            raise PluginError(f"{err} (on a synthetic {PROBE_SIZE[0]}×{PROBE_SIZE[1]} table-top frame at "
                              f"{PROBE_DEPTH_M} m, checked before the run)") from err.__cause__
    return plugin


def _kwargs_text(kwargs: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in kwargs.items())


def completion_predictor(completion):
    """``predict(rgb, depth, K)`` for ``transcg.evaluate.evaluate_predictor(..., with_intrinsics=True)``
    from any ``DepthCompletion`` (Table II rows of plug-ins): torch (1, 3, H, W) RGB in [0, 1] and
    (1, H, W) metres in, (1, H, W) metres out; the completion sees uint8 RGB and numpy arrays."""
    import torch

    def predict(rgb, depth, K):
        image = (rgb[0].permute(1, 2, 0).cpu().numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
        out = completion.complete(image, depth[0].cpu().numpy().astype(np.float32), K)
        return torch.from_numpy(np.asarray(out, dtype=np.float32))[None]

    return predict
