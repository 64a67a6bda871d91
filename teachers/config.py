"""Loading nested configs from YAML/TOML files plus ``key.sub=value`` CLI overrides.

Stage configs are frozen dataclasses (possibly nested). :func:`build_dataclass` turns a nested
dict into one, rejecting unknown keys and wrong types with a :class:`ConfigError` that names the
dotted key; :func:`apply_overrides` folds ``--set a.b=1`` style overrides into a dict.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from teachers.errors import ConfigError

T = TypeVar("T")


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML (``.yaml``/``.yml``), TOML (``.toml``) or JSON config file into a dict.

    Raises:
        ConfigError: Unknown extension, unreadable file or a top level that is not a mapping.
    """
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read config ({err})") from err
    try:
        if path.suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        elif path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ConfigError(f"{path}: unknown config extension {path.suffix!r}, expected "
                              ".yaml, .yml, .toml or .json")
    except (yaml.YAMLError, tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: not a valid config file ({err})") from err
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level is {type(data).__name__}, expected a mapping")
    return data


def apply_overrides(values: dict[str, Any], overrides: list[str],
                    fields: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Fold overrides into a copy of a nested dict.

    Args:
        values: The config as nested dicts.
        overrides: ``dotted.key=value`` strings (``--set``), values parsed as YAML scalars.
        fields: ``dotted.key -> value`` of typed command-line options, set as given (no
            parsing), after ``overrides``.

    Raises:
        ConfigError: An override without ``=``, or a key whose parent is not a section.
    """
    out = json.loads(json.dumps(values))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key.sub=value")
        key, raw = item.split("=", 1)
        set_dotted(out, key.strip(), yaml.safe_load(raw), f"override {item!r}")
    for key, value in (fields or {}).items():
        set_dotted(out, key, value, f"override {key!r}")
    return out


def flatten_dotted(values: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping as ``{"a.b.c": leaf}`` (a non-mapping is one leaf named ``prefix``)."""
    if not isinstance(values, Mapping):
        return {prefix.rstrip("."): values}
    out: dict[str, Any] = {}
    for key, value in values.items():
        out.update(flatten_dotted(value, f"{prefix}{key}."))
    return out


def differing_keys(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Sorted dotted keys whose leaves differ between two nested configs (or exist in one)."""
    a, b = flatten_dotted(old), flatten_dotted(new)
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def set_dotted(values: dict[str, Any], dotted: str, value: Any, where: str = "") -> None:
    """Set ``values["a"]["b"] = value`` for ``dotted`` ``"a.b"``, creating the levels.

    Raises:
        ConfigError: A level on the way is a value, not a section (``where`` names the source).
    """
    node = values
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{where or dotted}: {part} is not a section")
    node[parts[-1]] = value


def _convert(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key!r}: expected a mapping, got {value!r}")
        return build_dataclass(hint, value, prefix=f"{key}.")
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError as err:
            choices = [m.value for m in hint]
            raise ConfigError(f"config key {key!r}: {value!r} is not one of {choices}") from err
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key {key!r}: expected a list, got {value!r}")
        item_types = typing.get_args(hint)
        item = item_types[0] if item_types else Any
        return tuple(_convert(v, item, key) for v in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key {key!r}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r}: expected a string, got {value!r}")
        return value
    return value


def build_dataclass(cls: type[T], values: dict[str, Any], prefix: str = "") -> T:
    """Instantiate a (nested) dataclass from a dict, checking keys and types.

    Raises:
        ConfigError: Unknown key, wrong type, or a value the dataclass itself rejects.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"unknown config keys {[prefix + k for k in unknown]}; "
                          f"{prefix.rstrip('.') or cls.__name__} accepts {sorted(names)}")
    kwargs = {name: _convert(value, hints[name], prefix + name) for name, value in values.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {err}") from err


#: ``dataclasses.field(default=..., metadata=OMIT_AT_DEFAULT)``: a field that
#: :func:`dataclass_to_dict` leaves out while it holds its default. For a field added after
#: results exist whose default does exactly what the code did before it: configs that leave it
#: at the default keep their dict, so their config hash and recorded ``config.json`` (and the
#: runs they name) stay valid; ``build_dataclass`` gives the missing key its default back.
#: Such a default must never change (a config that omits the field would change meaning).
OMIT_AT_DEFAULT: Mapping[str, bool] = types.MappingProxyType({"teachers.omit_at_default": True})


def dataclass_to_dict(obj: Any) -> Any:
    """A (nested) dataclass as plain JSON-serialisable data (Enums by value).

    Fields marked :data:`OMIT_AT_DEFAULT` are left out while they equal their default.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: dataclass_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("teachers.omit_at_default")
                        and getattr(obj, f.name) == f.default)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [dataclass_to_dict(v) for v in obj]
    return obj
