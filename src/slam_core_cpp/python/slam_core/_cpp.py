"""Conversion of the typed dataclass configs to their C++ mirrors (the private _core structs)."""

import dataclasses
import functools

from slam_core import _core


def to_cpp(config, cpp_type, enums=None):
    """Copy every field of dataclass `config` onto a new `cpp_type`; the two must have the same field names.

    enums maps a field name to a dict from the dataclass's string value to the C++ enum value.
    """
    enums = enums or {}
    out = cpp_type()
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if field.name in enums:
            value = enums[field.name][value]
        if not hasattr(out, field.name):
            raise AttributeError("C++ %s has no field %r" % (cpp_type.__name__, field.name))
        setattr(out, field.name, value)
    return out


def cpp_field_names(cpp_type):
    """The data fields a bound C++ struct exposes (for the mirror tests)."""
    return sorted(n for n in dir(cpp_type()) if not n.startswith("_"))


def serialized(method):
    """The method under the object's `_lock`: the C++ calls behind it release the GIL, so this lock (not the GIL)
    keeps one object to one thread at a time. Cores shared between threads stay safe; distinct objects run in
    parallel."""

    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)

    return locked


__all__ = ["to_cpp", "cpp_field_names", "serialized", "_core"]
