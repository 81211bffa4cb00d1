"""YAML -> frozen dataclasses. Defaults live in code; unknown keys are errors that name the key.

Usage::

    @dataclass(frozen=True)
    class MyConfig:
        sigma_px: float = 0.3   # pixels

    cfg = from_dict(MyConfig, {"sigma_px": 0.5}, where="configs/x.yaml")
    cfg = load_yaml(MyConfig, "configs/x.yaml")
    d = to_dict(cfg)  # plain dict, for config_resolved.yaml
"""
from __future__ import annotations

import dataclasses
import math
import re
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from .errors import UserError
from .errors import shown as _shown

T = TypeVar("T")

__all__ = ["from_dict", "to_dict", "load_yaml", "read_yaml_mapping", "read_text_file", "override",
           "merge_mapping", "safe_load_yaml", "safe_dump_yaml"]


class _SafeLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """libyaml's parser with PyYAML's safe constructor and resolver when PyYAML was built with it
    (the wheels are): the same Python objects as ``yaml.safe_load``, errors with the same marks,
    about 10x faster (configs/run.yaml: ~16 -> ~1.5 ms, on every ``emse3 run`` start).

    One addition: YAML 1.2's floats with an exponent and no dot or no exponent sign (``1e-7``,
    ``5E3``, ``2.5e3``), which PyYAML's YAML 1.1 resolver reads as strings, so that
    ``tol: 1e-7`` is the number a user wrote instead of "expected a number, got '1e-7'".
    """


_SafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def safe_load_yaml(text: str) -> Any:
    """``yaml.safe_load(text)`` by the fastest safe loader available (:class:`_SafeLoader`),
    with YAML 1.2's exponent floats."""
    return yaml.load(text, Loader=_SafeLoader)


#: libyaml's emitter with PyYAML's safe representer: the same text as ``yaml.safe_dump`` for
#: the resolved run configuration (tests/test_io_calibration.py), ~5x faster (8 -> 1.5 ms)
_SAFE_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def safe_dump_yaml(data: Any, **kw: Any) -> str:
    """``yaml.safe_dump(data, **kw)`` by the fastest safe dumper available."""
    return yaml.dump(data, Dumper=_SAFE_DUMPER, **kw)


def _key(where: str, key: str) -> str:
    """``file`` + ``key`` -> ``file: key``; ``file: a.b`` + ``key`` -> ``file: a.b.key``."""
    return f"{where}.{key}" if ": " in where else f"{where}: {key}"


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise UserError(f"{where}: expected a mapping, got {type(value).__name__}")
        return _from_dict(tp, value, where)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:              # Optional[X]: X's own message
            return _convert(real[0], value, where)
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except (UserError, TypeError, ValueError):
                continue
        raise UserError(f"{where}: value {value!r} does not fit {tp}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise UserError(f"{where} is {value!r}; set it to a finite number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict | None, where: str = "config") -> T:
    """Build the frozen dataclass ``cls`` from ``data``; unknown keys raise UserError naming them.

    ``where`` names the source (a file, "command-line flags"); messages read
    ``<where>: <key path> is <value>; set it to <what>``.
    """
    return _from_dict(cls, data, where)


_FIELD_MSG = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*) ")


def _from_dict(cls: type[T], data: dict | None, where: str) -> T:
    data = data or {}
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - names)
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; "
                        f"known: {', '.join(sorted(names))}")
    kwargs = {k: _convert(hints[k], v, _key(where, k)) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        msg = str(e)
        m = _FIELD_MSG.match(msg)
        if m and m.group(1) in names:        # "chunk is 0; ..." -> "file: select.ransac.chunk is 0; ..."
            raise UserError(f"{_key(where, m.group(1))}{msg[m.end(1):]}") from None
        raise UserError(f"{where}: {msg}") from None


def to_dict(obj: Any) -> Any:
    """Dataclass -> plain dict/list/scalars (tuples become lists), for YAML output.

    A field whose metadata says ``omit_when_default`` is left out while it holds its default
    (a section that is off, e.g. ``window``: the runs without it keep their config and hash)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_when_default")
                        and getattr(obj, f.name) == _field_default(f))}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def _field_default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else None


def read_text_file(path: str | Path, what: str = "text file") -> str:
    """The text of a UTF-8 file; a binary or otherwise non-UTF-8 file is a UserError naming it."""
    p = Path(path)
    raw = p.read_bytes()
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise UserError(f"{_shown(p)}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset "
                        f"{e.start}; pass a {what})") from None


def read_yaml_mapping(path: str | Path) -> dict:
    """Read a YAML file that must hold a mapping; errors name the file."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{_shown(p)}: config file not found; pass an existing YAML file")
    text = read_text_file(p, "YAML file")
    try:
        data = safe_load_yaml(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise UserError(f"{_shown(p)}: not valid YAML{at}; fix the syntax") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{_shown(p)}: expected a YAML mapping at the top level")
    return data


def load_yaml(cls: type[T], path: str | Path) -> T:
    return from_dict(cls, read_yaml_mapping(path), where=str(path))


def override(cfg: T, where: str = "override", **changes: Any) -> T:
    """A copy of ``cfg`` with the non-None ``changes`` applied (validated like YAML values)."""
    changes = {k: v for k, v in changes.items() if v is not None}
    merged = to_dict(cfg)
    merged.update(changes)
    return from_dict(type(cfg), merged, where)


def merge_mapping(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``, mappings key by key (``matcher: {...}`` changes
    only the keys it names)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = (merge_mapping(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict)
                  else v)
    return out
