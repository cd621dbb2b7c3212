"""Strict loading of frozen dataclass trees from plain dicts (YAML files, ROS private parameters).

Every key must name a field (an unknown key is a ConfigError naming its dotted path), every value must have the
field's type (int for int, float or int for float, str, bool, nested dataclass, tuple of floats; for a float
also a string in scientific notation, 7e-05 or 1.0e5, which YAML 1.1 does not read as a number), and the result
is immutable. Dumping gives back the same dict, so a config round-trips through YAML and the parameter server.
"""

import dataclasses
import math
import re
import typing

import yaml

# A number in scientific notation without the dot or the exponent sign YAML 1.1 requires of a float.
_EXPONENT_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


class ConfigError(ValueError):
    """A configuration key or value that does not fit the typed tree; the message names the dotted key."""


def _type_name(tp):
    return getattr(tp, "__name__", str(tp))


def _coerce(value, tp, path):
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError("%s: expected a mapping for %s, got %r" % (path, tp.__name__, value))
        return from_dict(tp, value, path)
    origin = getattr(tp, "__origin__", None)
    if origin in (tuple, typing.Tuple):
        args = tp.__args__
        if not isinstance(value, (list, tuple)):
            raise ConfigError("%s: expected a list, got %r" % (path, value))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], "%s[%d]" % (path, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError("%s: expected %d values, got %d" % (path, len(args), len(value)))
        return tuple(_coerce(v, a, "%s[%d]" % (path, i)) for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError("%s: expected true/false, got %r" % (path, value))
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError("%s: expected an integer, got %r" % (path, value))
        return value
    if tp is float:
        if isinstance(value, str) and _EXPONENT_NUMBER.match(value):
            value = float(value)  # YAML 1.1 (PyYAML, rosparam) reads 7e-05 and 1.0e5 as strings
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError("%s: expected a number, got %r" % (path, value))
        if not math.isfinite(value):
            raise ConfigError("%s: expected a finite number, got %r" % (path, value))
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError("%s: expected a string, got %r" % (path, value))
        return value
    raise ConfigError("%s: unsupported field type %s" % (path, _type_name(tp)))


def from_dict(cls, data, path=""):
    """Build dataclass `cls` from `data`, with defaults for missing keys; unknown keys raise ConfigError."""
    if data is None:
        data = {}
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = path + "." if path else ""
        raise ConfigError(
            "unknown key%s %s (known: %s)"
            % ("s" if len(unknown) > 1 else "", ", ".join(where + str(k) for k in unknown), ", ".join(sorted(fields)))
        )
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _coerce(value, hints[name], (path + "." if path else "") + name)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError("%s: %s" % (path or cls.__name__, err))


def to_dict(config):
    """The plain dict (YAML-ready) of a dataclass tree; tuples become lists."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def merge(base, override):
    """Recursive dict merge: `override` wins; used to layer a YAML file, then ROS parameters, onto defaults."""
    out = dict(base)
    for key, value in (override or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def load_yaml(cls, path):
    """Load dataclass `cls` from a YAML file; errors name the file and the key."""
    with open(path, "rb") as f:
        raw = f.read()
    try:
        data = yaml.safe_load(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError("%s: not a text (UTF-8) file: byte %d is 0x%02x" % (path, err.start, raw[err.start]))
    except yaml.YAMLError as err:
        raise ConfigError("%s: not valid YAML: %s" % (path, err))
    if data is not None and not isinstance(data, dict):
        raise ConfigError("%s: the top level must be a mapping" % path)
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError("%s: %s" % (path, err))
