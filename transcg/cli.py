"""Argument types shared by the command-line scripts (``scripts/``).

Kept in the lowest package so that every script, whatever it drives, parses the same way.
"""

from __future__ import annotations

import argparse


def image_size(text: str) -> tuple[int, int]:
    """argparse type for an image size ``WxH`` (e.g. ``640x360``) -> (width, height) pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH such as 640x360, got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"image size must be positive, got {text!r}")
    return w, h


def positive_int(text: str) -> int:
    """argparse type for an integer >= 1 (worker counts, repeats ...)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def error_line(err: BaseException) -> str:
    """One line for the user: what was wrong, naming the path of a file-system error (the lines of a
    multi-line message joined by spaces)."""
    if isinstance(err, OSError) and err.filename is not None:
        what = err.strerror or type(err).__name__
        return f"error: {what}: {err.filename}"
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())  # one line, all of it
    return f"error: {text or type(err).__name__}"


#: What a script reports as one line instead of a traceback: file-system errors (a missing or
#: unwritable path) and ValueError, which the packages raise for bad input with a message naming
#: the argument or file (docs/architecture.md#conventions); e.g. ``sim.scene.SceneGenerationError``,
#: a scene whose objects cannot be arranged on its table, is one.
USER_ERRORS = (OSError, ValueError)


def cli_errors(main=None, *, also: tuple[type[BaseException], ...] = ()):
    """Decorator for a script's ``main(argv=None)``: a :data:`USER_ERRORS` exception becomes
    ``SystemExit("error: ...")`` (one line on stderr, exit status 1) instead of a traceback.

    ``@cli_errors(also=(SomeError,))`` adds an entry point's own errors that are the user's to fix
    (a device that does not answer, a driver that is not installed). A multi-line message is
    joined into one line."""
    import functools

    caught = USER_ERRORS + tuple(also)

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except caught as err:
                raise SystemExit(error_line(err)) from None

        return wrapper

    return decorate(main) if main is not None else decorate
