import dataclasses
from typing import Tuple

import pytest

from ekf_rgbd_slam.typed_config import ConfigError, from_dict, merge, to_dict


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = 1.0
    count: int = 2
    size: Tuple[float, float] = (1.0, 2.0)


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = "a"
    enabled: bool = True
    inner: Inner = Inner()


def test_round_trip_and_defaults():
    cfg = from_dict(Outer, {"inner": {"gain": 3}})
    assert cfg.inner.gain == 3.0 and isinstance(cfg.inner.gain, float)
    assert cfg.inner.count == 2
    assert from_dict(Outer, to_dict(cfg)) == cfg


@pytest.mark.parametrize("data, key", [({"inner": {"gian": 1.0}}, "inner.gian"), ({"nmae": "x"}, "nmae")])
def test_unknown_key_is_named(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict(Outer, data)


@pytest.mark.parametrize(
    "data, key",
    [
        ({"inner": {"count": 1.5}}, "inner.count"),
        ({"enabled": "yes"}, "enabled"),
        ({"inner": {"gain": True}}, "inner.gain"),
        ({"inner": {"size": [1.0]}}, "inner.size"),
    ],
)
def test_wrong_type_is_named(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict(Outer, data)


def test_merge_overrides_nested():
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}}) == {"a": {"b": 1, "c": 3}}


def test_scientific_notation_yaml_reads_as_a_string_is_a_number():
    """PyYAML (YAML 1.1, as rosparam and --param read values) takes 7e-05 and 1.0e5 for strings: a float field
    accepts them; other strings stay an error, and an int field takes no float."""
    import yaml

    for text, want in (("7e-05", 7e-05), ("1.0e5", 1.0e5), ("-2E3", -2000.0), (".5e-1", 0.05)):
        value = yaml.safe_load("gain: %s" % text)["gain"]
        cfg = from_dict(Outer, {"inner": {"gain": value}})
        assert cfg.inner.gain == want and isinstance(cfg.inner.gain, float)
    for bad in ("7e", "e5", "1.0", "seven", "1e5x", "inf"):
        with pytest.raises(ConfigError, match=r"inner\.gain"):
            from_dict(Outer, {"inner": {"gain": bad}})
    with pytest.raises(ConfigError, match=r"inner\.count"):
        from_dict(Outer, {"inner": {"count": "7e2"}})
