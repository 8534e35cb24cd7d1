"""Configuration dataclasses from plain dicts (a JSON file, the config in a weights file).

One set of rules for every config that is read back from JSON (:class:`transcg.train_config.TrainConfig`,
:class:`transcg.gated_dfnet.GatedHeightConfig`, :class:`transcg.convention.InputConvention`), so
that a typo in a key is refused the same way everywhere instead of being dropped or surfacing as
a ``TypeError`` from the dataclass's constructor.
"""

from __future__ import annotations

import dataclasses
import types
import typing


def config_from_dict(cls: type, values, where: str | None = None):
    """``cls(**values)`` for a dataclass ``cls``, with the checks a dict read from JSON needs.

    - ``values`` must be a dict;
    - every key must be a field of ``cls``, and every field without a default must be given;
    - a list becomes a tuple where the field is declared a tuple (``tuple[...]``, alone or in a
      union such as ``tuple[int, int] | None``): JSON has no tuples, and a frozen config keeps
      its sequences hashable. Other values are passed on as they are (a dict stays a dict, its
      contents untouched);
    - fields not in ``values`` keep their defaults (``default_factory`` ones included).

    ``cls``'s own ``__post_init__`` then checks the values. Nothing in ``values`` is mutated.

    Args:
        cls: a dataclass type.
        values: the dict, e.g. ``json.load``'s result.
        where: what the dict is, for the messages (default: ``cls``'s name), e.g. a file path.

    Raises:
        ValueError: ``values`` is not a dict (the message names its type), has keys that are not
            fields (it names them and the known ones), or lacks a required field (it names it).
    """
    where = where or cls.__name__
    if not isinstance(values, dict):
        raise ValueError(f"{where} must be a JSON object (a dict of {cls.__name__} fields), "
                         f"got {type(values).__name__}")
    fields = dataclasses.fields(cls)
    known = [f.name for f in fields]
    unknown = sorted(set(values) - set(known), key=str)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(known)}")
    missing = [f.name for f in fields if f.name not in values
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ValueError(f"{where}: missing the required keys {missing}")
    hints = typing.get_type_hints(cls)
    return cls(**{k: tuple(v) if isinstance(v, list) and _is_tuple(hints.get(k)) else v
                  for k, v in values.items()})


def _is_tuple(hint) -> bool:
    """Whether a type hint is a tuple, or a union with a tuple among its members."""
    if hint is tuple or typing.get_origin(hint) is tuple:
        return True
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is_tuple(arg) for arg in typing.get_args(hint))
    return False
