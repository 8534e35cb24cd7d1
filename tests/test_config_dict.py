"""transcg.config_dict.config_from_dict: one set of rules for configs read back from JSON."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from transcg.config_dict import config_from_dict
from transcg.convention import InputConvention
from transcg.gated_dfnet import GatedHeightConfig
from transcg.train_config import TrainConfig


@dataclass(frozen=True)
class _Config:
    name: str
    size: tuple[int, int] = (320, 240)
    crop: tuple[int, int] | None = None
    names: list[str] = field(default_factory=list)
    model: dict = field(default_factory=lambda: {"hidden": 64, "sizes": [1, 2]})


def test_unknown_keys_are_refused_with_their_names_and_the_known_ones():
    with pytest.raises(ValueError, match=r"cfg.json: unknown keys \['colour', 'sise'\]; expected some of "
                                         r"\['crop', 'model', 'name', 'names', 'size'\]"):
        config_from_dict(_Config, {"name": "a", "sise": [1, 2], "colour": 3}, "cfg.json")


def test_lists_become_tuples_only_where_the_field_is_a_tuple():
    values = {"name": "a", "size": [64, 48], "crop": [32, 32], "names": ["x"], "model": {"sizes": [3]}}
    cfg = config_from_dict(_Config, values)
    assert cfg.size == (64, 48) and cfg.crop == (32, 32)
    assert isinstance(cfg.size, tuple) and isinstance(cfg.crop, tuple)
    assert cfg.names == ["x"] and cfg.model == {"sizes": [3]}  # a list field and a dict's contents as given
    assert values["size"] == [64, 48]  # the input is not mutated
    assert config_from_dict(_Config, {"name": "a", "crop": None}).crop is None


def test_absent_fields_keep_their_defaults_nested_ones_included():
    cfg = config_from_dict(_Config, {"name": "a"})
    assert cfg == _Config(name="a")
    assert cfg.model == {"hidden": 64, "sizes": [1, 2]} and cfg.size == (320, 240)
    assert TrainConfig.from_dict({"data_root": "x", "out_dir": "y"}).model == {"hidden": 64, "num_layers": 5,
                                                                               "growth": 12}


@pytest.mark.parametrize("values", [[("name", "a")], "name=a", None, 3])
def test_a_non_dict_is_refused(values):
    with pytest.raises(ValueError, match=r"weights\.json must be a JSON object .* got "):
        config_from_dict(_Config, values, "weights.json")


def test_a_missing_required_field_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match=r"_Config: missing the required keys \['name'\]"):
        config_from_dict(_Config, {"size": [1, 2]})
    with pytest.raises(ValueError, match=r"missing the required keys \['out_dir'\]"):
        TrainConfig.from_dict({"data_root": "x"})


def test_the_configs_round_trip_through_it():
    gated = GatedHeightConfig(target="residual", default_intrinsics=(1.0, 1.2, 0.5, 0.5))
    assert GatedHeightConfig.from_dict(gated.to_dict()) == gated  # to_dict writes lists
    assert InputConvention.from_dict(InputConvention(kind="official").to_dict()) == InputConvention(kind="official")
    with pytest.raises(ValueError, match=r"w\.safetensors: input_convention: unknown keys \['knd'\]"):
        InputConvention.from_dict({"knd": "official"}, "w.safetensors")
    with pytest.raises(ValueError, match=r"TrainConfig\.variant: unknown keys \['gated'\]"):
        TrainConfig(data_root="x", out_dir="y", variant={"gated": True})
