"""Recipes: TOML files in ``pipelines/`` (installed as ``mov3d.pipelines``) with ``--set key=value`` overrides.

Every recipe starts from ``pipelines/base.toml``, which lists every key with its default; a recipe may
``extends = "other"`` another recipe, and overrides only what differs. An unknown key, or a value of the
wrong type, fails at once with the key's name (before any work starts).

``--config`` takes a recipe name (``3dmov``, ``demo``, ...) or a path to a ``.toml`` file.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import tomllib
import typing
from importlib import resources
from pathlib import Path
from typing import Any

from mov3d.errors import ConfigError

DEFAULT_RECIPE = "3dmov"
_BASE = "base"


def recipe_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("mov3d.pipelines").iterdir() if p.name.endswith(".toml"))


def _read(name_or_path: str) -> tuple[dict, str]:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"recipe file {p} does not exist")
        text, where = p.read_text(), str(p)
    else:
        res = resources.files("mov3d.pipelines") / f"{name_or_path}.toml"
        if not res.is_file():
            raise ConfigError(f"no recipe named {name_or_path!r}; available: {', '.join(recipe_names())}")
        text, where = res.read_text(), f"pipelines/{name_or_path}.toml"
    try:
        return tomllib.loads(text), where
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from None


def _merge(base: dict, over: dict, defaults: dict | None, where: str, prefix: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        name = f"{prefix}{key}"
        ref = None if defaults is None else defaults.get(key, _MISSING)
        if ref is _MISSING:
            raise ConfigError(f"{where}: unknown key {name!r}")
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            sub_defaults = ref if isinstance(ref, dict) and ref else None  # an empty table takes any keys
            out[key] = _merge(out[key], value, sub_defaults, where, name + ".")
        else:
            if ref is not None and ref is not _MISSING:
                _check_type(name, ref, value, where)
            out[key] = copy.deepcopy(value)
    return out


_MISSING = object()


def _check_type(name: str, ref: Any, value: Any, where: str) -> None:
    if isinstance(ref, bool) or isinstance(value, bool):
        ok = isinstance(ref, bool) == isinstance(value, bool)
    elif isinstance(ref, (int, float)):
        ok = isinstance(value, (int, float)) and (isinstance(ref, float) or isinstance(value, int))
    else:
        ok = isinstance(value, type(ref))
    if not ok:
        raise ConfigError(f"{where}: key {name!r} must be {type(ref).__name__}, got {type(value).__name__} {value!r}")


def load_recipe(name_or_path: str | None = None, overrides: list[str] | None = None,
                recorded: dict[str, Any] | None = None) -> dict:
    """The resolved recipe: base.toml <- extended recipes <- this recipe <- ``recorded`` (dotted keys a work
    directory remembers, mov3d.store.record) <- ``--set`` overrides."""
    base, _ = _read(_BASE)
    chain = []
    name = name_or_path or DEFAULT_RECIPE
    seen = set()
    while name and name != _BASE:
        if name in seen:
            raise ConfigError(f"recipe {name!r} extends itself")
        seen.add(name)
        doc, where = _read(name)
        chain.append((doc, where))
        name = doc.pop("extends", None)
    recipe = copy.deepcopy(base)
    for doc, where in reversed(chain):
        recipe = _merge(recipe, doc, base, where)
    for key, value in (recorded or {}).items():
        recipe = _merge(recipe, nest(key, value), base, "the work directory's build.json")
    for item in overrides or []:
        recipe = _merge(recipe, parse_override(item), base, "--set")
    recipe["recipe"] = {"name": name_or_path or DEFAULT_RECIPE}
    return recipe


def nest(dotted: str, value: Any) -> dict:
    """``("a.b.c", v)`` -> ``{"a": {"b": {"c": v}}}``."""
    out: dict = {}
    cur = out
    parts = dotted.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out


def apply_options(recipe: dict, options: dict[str, Any], where: str = "option") -> dict:
    """Set dotted keys from command-line options (None = not given), with the same key and type checks as a recipe."""
    base, _ = _read(_BASE)
    for key, value in options.items():
        if value is not None:
            recipe = _merge(recipe, nest(key, value), base, where)
    return recipe


def parse_override(item: str) -> dict:
    """``a.b.c=VALUE`` -> ``{"a": {"b": {"c": VALUE}}}``; VALUE is TOML (``3``, ``true``, ``[1,2]``) or a bare string."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set expects key=value, got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return nest(key.strip(), value)


@functools.lru_cache(maxsize=1)
def _base_recipe() -> dict:
    return load_recipe(_BASE)


def base_default(dotted: str) -> Any:
    """The default of recipe key ``dotted`` (``"policy.bounds"``): base.toml's value, read on first use (never at
    import time) and cached. Code that needs a recipe default outside a recipe (a config dataclass's field default,
    a library function's keyword default) asks here, so base.toml stays the one place every default is written."""
    return copy.deepcopy(get(_base_recipe(), dotted))


def get(recipe: dict, dotted: str) -> Any:
    cur: Any = recipe
    for p in dotted.split("."):
        if not isinstance(cur, dict) or p not in cur:
            raise ConfigError(f"recipe has no key {dotted!r}")
        cur = cur[p]
    return cur


def recipe_field(dotted: str, cast=None):
    """A config dataclass field whose default is base.toml's value of recipe key ``dotted`` (``cast`` applied,
    e.g. ``tuple`` for a TOML list), read when an instance is made, never at import time. The key travels in the
    field's metadata (``"recipe"``), so ``DictConfig.recipe_values`` builds the config of any recipe from the same
    field list."""
    def default():
        value = base_default(dotted)
        return cast(value) if cast is not None else value

    return dataclasses.field(default_factory=default, metadata={"recipe": dotted, "cast": cast})


class DictConfig:
    """``to_dict`` / ``from_dict`` for a config dataclass saved beside weights as JSON: tuple fields (annotated
    ``tuple``) travel as lists and come back as tuples; keys the class does not know (a newer file) are ignored;
    missing keys take the field's default. ``recipe_values``: the fields declared with ``recipe_field``, read
    from a resolved recipe."""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict):
        fields = cls.__dataclass_fields__
        tuples = _tuple_fields(cls)
        return cls(**{k: tuple(v) if k in tuples else v for k, v in d.items() if k in fields})

    @classmethod
    def recipe_values(cls, recipe: dict) -> dict:
        """``{field: recipe value}`` for every field declared with ``recipe_field`` (its ``cast`` applied)."""
        out = {}
        for f in dataclasses.fields(cls):
            if "recipe" in f.metadata:
                value = get(recipe, f.metadata["recipe"])
                out[f.name] = f.metadata["cast"](value) if f.metadata["cast"] is not None else value
        return out


def _tuple_fields(cls) -> set[str]:
    """The fields of dataclass ``cls`` annotated ``tuple`` (or ``tuple[...]``), whatever their default."""
    hints = typing.get_type_hints(cls)
    return {f.name for f in dataclasses.fields(cls)
            if hints.get(f.name) is tuple or typing.get_origin(hints.get(f.name)) is tuple}
