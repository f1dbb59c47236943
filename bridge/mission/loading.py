"""Read a mission YAML file into a typed `Mission`, turning every problem into a ConfigError.

A missing or unreadable file, a YAML syntax error, an empty file, a top level that is not a
mapping and every schema violation become `ConfigError`s whose `field` is the dotted path of
the key (``swarms[1].vehicles[0].start_enu_m``). Several schema errors are reported at once
through `MissionErrors`, itself a ConfigError (so the CLI maps it to exit status 2).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

import numpy as np

from bridge.errors import ConfigError
from bridge.mission import checks
from bridge.mission.safe_io import MAX_MISSION_BYTES, decode_text, load_yaml_bounded, read_bounded, short_repr
from bridge.mission.schema import UNION_TAGS, Mission

__all__ = ["MissionErrors", "load_mission", "parse_mission", "format_loc"]

#: Largest mission file read, bytes; a mission is a few kB, anything huge is a mistake.
MAX_FILE_BYTES = MAX_MISSION_BYTES
#: Problems listed in an error message; the rest are counted (all are in `MissionErrors.errors`).
MAX_LISTED = 30


class MissionErrors(ConfigError):
    """Several configuration errors at once; `errors` holds each (field, reason).

    `field` and `reason` are those of the first error, so code that handles a single
    ConfigError still gets a sensible answer.
    """

    def __init__(self, errors: Sequence[ConfigError], *, source: str | None = None) -> None:
        if not errors:
            raise ValueError("MissionErrors needs at least one error")
        self.errors = tuple(errors)
        self.source = source
        super().__init__(self.errors[0].field, self.errors[0].reason)

    def __str__(self) -> str:
        if len(self.errors) == 1:
            return str(self.errors[0])
        where = f" in {self.source}" if self.source else ""
        lines = [f"{len(self.errors)} problems{where}:"]
        lines += [f"  {e.field}: {e.reason}" for e in self.errors[:MAX_LISTED]]
        if len(self.errors) > MAX_LISTED:
            lines.append(f"  ... and {len(self.errors) - MAX_LISTED} more")
        return "\n".join(lines)


def format_loc(loc: Iterable[str | int]) -> str:
    """Dotted path of a pydantic location: ``('swarms', 1, 'radius_m')`` -> ``swarms[1].radius_m``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in UNION_TAGS:
            continue
        else:
            out += f".{part}" if out else str(part)
    return out or "(top level)"


def _short(value: Any) -> str:
    """A hostile value in an error message: bounded work, whatever its size (`short_repr`)."""
    return short_repr(value, limit=40)


def _known_keys(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """The keys allowed at `loc`'s parent, walking the schema (for 'did you mean' hints)."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int) or part in UNION_TAGS:
            continue
        fields = getattr(current, "model_fields", None)
        if not fields or part not in fields:
            return []
        current = _inner_model(fields[part].annotation)
        if current is None:
            return []
    fields = getattr(current, "model_fields", None)
    return list(fields) if fields else []


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    """The BaseModel inside an annotation such as ``tuple[SwarmSpec, ...] | None``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _inner_model(arg)
        if found is not None:
            return found
    for arg in getattr(annotation, "__metadata__", ()) or ():
        found = _inner_model(arg)
        if found is not None:
            return found
    origin = getattr(annotation, "__origin__", None)
    if origin is not None and origin is not annotation:
        return _inner_model(origin)
    return None


def _reason(err: ErrorDetails) -> str:
    """A short, plain reason for one pydantic error."""
    kind = err["type"]
    ctx = err.get("ctx") or {}
    value = err.get("input")
    loc = err["loc"]
    if kind == "missing":
        if loc and isinstance(loc[-1], int):
            return "too few numbers (expected a pair, e.g. [x, y])"
        return "required key is missing"
    if kind == "extra_forbidden":
        known = _known_keys(Mission, loc)
        hint = difflib.get_close_matches(str(loc[-1]), known, n=1)
        return "unknown key" + (f" (did you mean '{hint[0]}'?)" if hint else "")
    if kind in ("float_type", "int_type", "float_parsing", "int_parsing"):
        what = "an integer" if kind.startswith("int") else "a number"
        return f"expected {what}, got {_short(value)}"
    if kind == "int_from_float":
        return f"expected an integer, got {_short(value)}"
    if kind == "bool_type":
        return f"expected true or false, got {_short(value)}"
    if kind == "string_type":
        return f"expected a string, got {_short(value)}"
    if kind == "finite_number":
        return f"must be a finite number, got {_short(value)}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        return f"must be {op} {bound}, got {_short(value)}"
    if kind in ("tuple_type", "list_type"):
        return f"expected a list, got {_short(value)}"
    if kind == "too_long":
        return f"too many items (at most {ctx.get('max_length', '?')})"
    if kind == "too_short":
        return f"too few items (at least {ctx.get('min_length', '?')})"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a mapping of keys, got {_short(value)}"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected', '?')}, got {_short(value)}"
    if kind == "string_pattern_mismatch":
        return (
            f"{_short(value)} is not a valid name (letters, digits, '_', '.', '-', "
            "starting with a letter or digit, at most 32 characters)"
        )
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "value_error":
        return _cut(str(ctx.get("error", err["msg"])))
    if kind == "union_tag_invalid":
        return f"unexpected value {_short(value)}"
    msg = _cut(str(err["msg"])).rstrip(".")
    return msg[:1].lower() + msg[1:]


def _cut(text: str, limit: int = 300) -> str:
    """A message cut to `limit` characters (a validator's text is ours, but never unbounded)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def errors_from_validation(exc: ValidationError) -> list[ConfigError]:
    """One ConfigError per pydantic error, in the order pydantic found them."""
    out: list[ConfigError] = []
    seen: set[tuple[str, str]] = set()
    errors = exc.errors(include_url=False)
    for err in errors:
        # pydantic checks a list's length on the items that validated, so a list whose only
        # item is wrong is also reported as too short: keep the item's error alone.
        if err["type"] == "too_short" and any(
            len(o["loc"]) > len(err["loc"]) and tuple(o["loc"][: len(err["loc"])]) == tuple(err["loc"]) for o in errors
        ):
            continue
        field = format_loc(err["loc"])
        reason = _reason(err)
        if (field, reason) not in seen:
            seen.add((field, reason))
            out.append(ConfigError(field, reason))
    return out


def parse_mission(data: Any, *, source: str = "mission") -> Mission:
    """Validate already-parsed YAML data (a mapping) into a `Mission`."""
    if data is None:
        raise ConfigError("(file)", f"{source} is empty")
    if not isinstance(data, dict):
        raise ConfigError(
            "(top level)", f"expected a mapping of keys (name, area, swarms, ...), got {type(data).__name__}"
        )
    bad_keys = [k for k in data if not isinstance(k, str)]
    if bad_keys:
        raise ConfigError("(top level)", f"keys must be strings, got {_short(bad_keys[0])}")
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionErrors(errors_from_validation(exc), source=source) from None
    extent = _enu_extent_errors(mission)
    if extent:
        raise MissionErrors(extent, source=source)
    return mission


def _enu_points(mission: Mission) -> list[tuple[str, Sequence[tuple[float, float]]]]:
    """(field, points) of every ENU point list of a mission, for the extent rule."""
    out: list[tuple[str, Sequence[tuple[float, float]]]] = []
    area = mission.area
    if area.enu_m is not None:
        out.append(("area.enu_m", area.enu_m))
    for k, zone in enumerate(area.exclusions):
        if zone.enu_m is not None:
            out.append((f"area.exclusions[{k}].enu_m", zone.enu_m))
        if zone.center_enu_m is not None:
            out.append((f"area.exclusions[{k}].center_enu_m", (zone.center_enu_m,)))
    for s, swarm in enumerate(mission.swarms):
        for v, vehicle in enumerate(swarm.vehicles):
            if vehicle.start_enu_m is not None:
                out.append((f"swarms[{s}].vehicles[{v}].start_enu_m", (vehicle.start_enu_m,)))
        if swarm.start_region_enu_m is not None:
            out.append((f"swarms[{s}].start_region_enu_m", swarm.start_region_enu_m))
    return out


def _enu_extent_errors(mission: Mission) -> list[ConfigError]:
    """Every ENU point within 50 km of a geographic origin (the rule lat/lon points obey), or
    within 1,000 km of a local mission's origin: one error per list, naming its first far point."""
    geographic = mission.origin is not None
    errors: list[ConfigError] = []
    for field, points in _enu_points(mission):
        if not points:
            continue
        problem = checks.enu_extent_problem(np.array(points, dtype=float), geographic=geographic)
        if problem is not None:
            k, reason = problem
            single = field.endswith(("start_enu_m", "center_enu_m"))  # one point, not a list
            errors.append(ConfigError(field if single else f"{field}[{k}]", reason))
    return errors


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file (schema only; see `resolve_mission` for the rest).

    The file goes through `safe_io`'s bounds: a regular file (no device or FIFO, also behind a
    symlink) of at most `MAX_MISSION_BYTES`, UTF-8, YAML with unique keys, at most
    `MAX_YAML_NODES` nodes with aliases expanded and nesting at most 64 deep.
    Raises ConfigError (or MissionErrors) for every problem, never a bare OSError or YAMLError.
    """
    path = Path(path)
    field = str(path)
    data = load_yaml_bounded(
        decode_text(read_bounded(path, field=field, max_bytes=MAX_MISSION_BYTES), field=field), field=field
    )
    if data is None:
        raise ConfigError(field, "mission file is empty")
    return parse_mission(data, source=field)
