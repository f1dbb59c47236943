"""The one door every input file goes through: bounded reads, bounded parses, bounded messages.

A mission file, an area file and a signing key all come from an operator's disk, and any of
them can be a mistake or an attack: a device (``/dev/zero`` reports ``st_size`` 0 and never
ends), a FIFO (a plain ``open`` blocks until a writer comes), a symlink to either, a file of
gigabytes, JSON nested 100,000 deep (CPython's parser raises RecursionError), a YAML alias
bomb (a 1 kB file whose expansion is billions of nodes: harmless to PyYAML, which shares the
nodes, but fatal to whatever walks the value afterwards, including an error message that
``repr``s it), duplicate keys (the last silently wins) or NaN literals.

Each function here refuses such input before the expensive work, as a
`bridge.errors.ConfigError(field, reason)` whose reason names the file and the bound:

- `read_bounded`: regular files only, checked with ``fstat`` on the descriptor that is then
  read (no window between the check and the open), opened non-blocking (a FIFO never blocks),
  read in a loop of at most ``max_bytes + 1`` bytes (``st_size`` is never trusted);
- `decode_text`: UTF-8 with an optional byte-order mark, the offset of the first bad byte;
- `load_json_bounded`: the nesting depth measured by a linear scan before ``json.loads``,
  duplicate keys, NaN/Infinity and out-of-range numbers refused;
- `load_yaml_bounded`: a `SafeLoader` that counts nodes as it composes them, aliases counted
  expanded, nesting bounded before it recurses, duplicate keys refused;
- `short_repr`: what an error message may say about a value: bounded work whatever its size.

The size constants are the project's input bounds, shared by every reader.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bridge.errors import ConfigError
from planner.area import MAX_AREA_VERTICES
from planner.freespace import MAX_AREA_HOLES

__all__ = [
    "MAX_AREA_FILE_BYTES",
    "MAX_AREA_HOLES",
    "MAX_AREA_VERTICES",
    "MAX_JSON_DEPTH",
    "MAX_KEY_FILE_BYTES",
    "MAX_KMZ_UNCOMPRESSED_BYTES",
    "MAX_MISSION_BYTES",
    "MAX_RASTER_CELLS",
    "MAX_YAML_NODES",
    "decode_text",
    "format_bytes",
    "load_json_bounded",
    "load_yaml_bounded",
    "read_bounded",
    "short_repr",
]

#: Largest mission YAML file, bytes (a mission is a few kB; a large raster a few hundred).
MAX_MISSION_BYTES = 4 * 1024 * 1024
#: Largest area file (GeoJSON, .plan, KML), bytes.
MAX_AREA_FILE_BYTES = 16 * 1024 * 1024
#: Largest signing key file, bytes (a key is 64 hex digits or 44 base64 characters).
MAX_KEY_FILE_BYTES = 4 * 1024
#: Largest total uncompressed size of a KMZ archive's members read, bytes (the zip-bomb bound).
MAX_KMZ_UNCOMPRESSED_BYTES = 64 * 1024 * 1024
# MAX_AREA_VERTICES (most vertices of a ring, and of an area's rings together) and
# MAX_AREA_HOLES (most no-fly zones of an area) are the planner's own bounds, imported above.
#: Most cells in a raster density (rows x columns).
MAX_RASTER_CELLS = 100_000
#: Deepest nesting of JSON arrays and objects (a GeoJSON MultiPolygon is 4 deep).
MAX_JSON_DEPTH = 64
#: Most YAML nodes in a mission, aliases counted expanded (above MAX_RASTER_CELLS on purpose,
#: so that a large raster is refused by the raster's own bound, which names the field).
MAX_YAML_NODES = 200_000

_READ_CHUNK_BYTES = 1 << 20


def format_bytes(n_bytes: int) -> str:
    """``16 MiB``, ``4 KiB``, ``512 bytes``: a size bound as an operator reads it."""
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n_bytes >= size and n_bytes % size == 0:
            return f"{n_bytes // size} {unit}"
    return f"{n_bytes} bytes"


def _kind_of(mode: int) -> str:
    """What a file that is not a regular file is, for the error message."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    return "not a regular file"


def _not_regular(path: Path, mode: int) -> str:
    kind = _kind_of(mode)
    return f"{path} is {kind}, not a regular file" if kind != "not a regular file" else f"{path} is not a regular file"


def read_bounded(path: Path, *, field: str, max_bytes: int) -> bytes:
    """The bytes of the regular file `path` (symlinks followed), at most `max_bytes` of them.

    The file is opened non-blocking and without becoming a controlling terminal, then checked
    with ``fstat`` on the opened descriptor: a FIFO, a device, a socket or a directory is
    refused without a single read, and a swap between the check and the open is impossible.
    The read loop stops after ``max_bytes + 1`` bytes whatever ``st_size`` says.
    Raises ConfigError(`field`, reason naming `path`).
    """
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ConfigError(field, f"file not found: {path}") from None
    except OSError as exc:
        if exc.errno == errno.ENXIO:  # a Unix socket (or a FIFO's peer missing for writes)
            try:
                raise ConfigError(field, _not_regular(path, os.stat(path).st_mode)) from None
            except OSError:
                pass
        raise ConfigError(field, f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(field, _not_regular(path, mode))
        chunks: list[bytes] = []
        remaining = max_bytes + 1
        while remaining > 0:
            try:
                chunk = os.read(fd, min(remaining, _READ_CHUNK_BYTES))
            except BlockingIOError:  # not for a regular file; kept so a read can never spin
                break
            if not chunk:
                break
            chunks.append(chunk)
            remaining -= len(chunk)
    except OSError as exc:
        raise ConfigError(field, f"cannot read {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if remaining <= 0:
        raise ConfigError(field, f"{path} is larger than {format_bytes(max_bytes)}")
    return b"".join(chunks)


def decode_text(data: bytes, *, field: str) -> str:
    """`data` as UTF-8 text, a leading byte-order mark dropped.

    Raises ConfigError(`field`, ...) naming the offset of the first undecodable byte (never
    the byte itself: the text may be a secret).
    """
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(field, f"not UTF-8 text (undecodable byte at offset {exc.start})") from None


def short_repr(value: object, *, limit: int = 80) -> str:
    """A description of `value` at most about `limit` characters long, in bounded work.

    Scalars are shown (strings cut), a small flat list or mapping is shown item by item, any
    other container as its type and length: nothing here walks, formats or hashes the whole
    of a value that may be a billion-node alias expansion or an integer of a million digits.
    """
    limit = max(limit, 8)
    if value is None or isinstance(value, bool):
        return repr(value)
    if isinstance(value, int):
        if value.bit_length() > 3 * limit:  # repr of a huge int is quadratic (and may be refused)
            return f"an integer of {value.bit_length()} bits"
        return _cut(repr(value), limit)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str | bytes | bytearray):
        head = value[: limit + 1]
        text = repr(head if len(value) <= limit else value[: limit - 3])
        return text if len(value) <= limit else f"{text[:-1]}...{text[-1]} ({len(value)} characters)"
    if isinstance(value, list | tuple):
        kind = "list" if isinstance(value, list) else "tuple"
        if len(value) <= 8 and all(_is_scalar(v) for v in value):
            shown = "[" + ", ".join(short_repr(v, limit=limit // 2) for v in value) + "]"
            if len(shown) <= limit:
                return shown
        return f"a {kind} of {len(value)} items"
    if isinstance(value, dict):
        if len(value) <= 4 and all(_is_scalar(k) and _is_scalar(v) for k, v in value.items()):
            shown = "{" + ", ".join(f"{short_repr(k, limit=20)}: {short_repr(v, limit=20)}" for k, v in value.items())
            if len(shown) + 1 <= limit:
                return shown + "}"
        return f"a mapping of {len(value)} keys"
    if isinstance(value, set | frozenset):
        return f"a set of {len(value)} items"
    return f"a {type(value).__name__}"


def _is_scalar(value: object) -> bool:
    return value is None or isinstance(value, bool | int | float | str | bytes)


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --- JSON -----------------------------------------------------------------------------------

# A JSON string, escapes included (the unrolled form: linear, no backtracking).
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON `text`, by a linear scan.

    Brackets inside strings do not count. On malformed text the figure is only an estimate,
    which is enough: the parser then refuses the text anyway.
    """
    bare = _JSON_STRING.sub('""', text)
    codes = np.frombuffer(bare.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    steps = np.zeros(codes.shape, dtype=np.int64)
    steps[(codes == ord("[")) | (codes == ord("{"))] = 1
    steps[(codes == ord("]")) | (codes == ord("}"))] = -1
    if steps.size == 0:
        return 0
    return int(max(0, np.cumsum(steps).max()))


class _Refused(Exception):
    """Raised from inside a parser's hook; the caller turns it into a ConfigError."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _json_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Refused(f"duplicate key {short_repr(key)}")
        out[key] = value
    return out


def _json_constant(name: str) -> Any:
    raise _Refused(f"{name} is not a number JSON allows")


def _json_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"number {_cut(text, 40)} is out of range")
    return value


def load_json_bounded(text: str, *, field: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse JSON `text` with its depth bounded before parsing, keys unique, numbers finite.

    Raises ConfigError(`field`, ...) with the line and column of a syntax error.
    """
    depth = json_depth(text)
    if depth > max_depth:
        raise ConfigError(field, f"JSON nested {depth} deep (at most {max_depth})")
    try:
        return json.loads(text, object_pairs_hook=_json_pairs, parse_constant=_json_constant, parse_float=_json_float)
    except _Refused as exc:
        raise ConfigError(field, f"JSON: {exc.reason}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(field, f"JSON syntax error at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:  # an integer past int's digit limit, say
        raise ConfigError(field, f"JSON: {_cut(str(exc), 80)}") from None


# --- YAML -----------------------------------------------------------------------------------

_MERGE_TAG = "tag:yaml.org,2002:merge"


class BoundedSafeLoader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML ships no types
    """PyYAML's SafeLoader with bounds: nesting depth, node count (aliases expanded) and
    duplicate keys, each checked while composing, before anything is constructed."""

    max_depth: int = MAX_JSON_DEPTH
    max_nodes: int = MAX_YAML_NODES

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        # The expanded size of every composed node (a node and all it holds, aliases
        # followed), keyed by id: the document keeps every node alive while it is composed.
        self._sizes: dict[int, int] = {}

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            anchor = self.peek_event().anchor
            target = self.anchors.get(anchor) if anchor is not None else None
            if target is not None and id(target) not in self._sizes:
                mark = self.peek_event().start_mark
                raise _Refused(f"YAML alias *{short_repr(anchor, limit=40)} refers to itself at line {mark.line + 1}")
        self._depth += 1
        if self._depth > self.max_depth:
            mark = self.peek_event().start_mark
            raise _Refused(f"YAML nested deeper than {self.max_depth} levels at line {mark.line + 1}")
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if node is None:
            return None
        size = self._sizes.get(id(node))
        if size is None:
            size = 1 + self._children_size(node)
            self._sizes[id(node)] = size
        if size > self.max_nodes:
            raise _Refused(
                f"YAML expands to more than {self.max_nodes} nodes (aliases counted expanded) "
                f"at line {node.start_mark.line + 1}"
            )
        return node

    def _children_size(self, node: Any) -> int:
        if isinstance(node, yaml.SequenceNode):
            return sum(self._sizes.get(id(child), 1) for child in node.value)
        if isinstance(node, yaml.MappingNode):
            self._check_duplicates(node)
            return sum(self._sizes.get(id(k), 1) + self._sizes.get(id(v), 1) for k, v in node.value)
        return 0

    def _check_duplicates(self, node: Any) -> None:
        """Refuse a mapping that states a key twice (the last would silently win).

        Scalar keys are compared by tag and resolved value, so ``1`` and ``"1"`` differ;
        keys brought in by a merge (``<<: *defaults``) may be overridden, as YAML says.
        """
        seen: set[tuple[str, str]] = set()
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == _MERGE_TAG:
                continue
            key = (key_node.tag, key_node.value)
            if key in seen:
                raise _Refused(f"duplicate key {short_repr(key_node.value)} at line {key_node.start_mark.line + 1}")
            seen.add(key)


def load_yaml_bounded(
    text: str, *, field: str, max_depth: int = MAX_JSON_DEPTH, max_nodes: int = MAX_YAML_NODES
) -> Any:
    """Parse one YAML document safely within bounds (see `BoundedSafeLoader`).

    Raises ConfigError(`field`, ...) for a syntax error (with line and column), a bound
    passed, a duplicate key or a value PyYAML cannot construct.
    """
    loader_type = type("_Loader", (BoundedSafeLoader,), {"max_depth": max_depth, "max_nodes": max_nodes})
    loader: BoundedSafeLoader | None = None
    try:
        loader = loader_type(text)  # the reader checks every character here
        return loader.get_single_data()
    except _Refused as exc:
        raise ConfigError(field, exc.reason) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(field, f"YAML syntax error{where}: {_cut(str(problem), 120)}") from None
    except (ValueError, OverflowError, RecursionError) as exc:  # an int past the digit limit, say
        raise ConfigError(field, f"YAML value cannot be read: {_cut(str(exc), 80)}") from None
    finally:
        if loader is not None:
            loader.dispose()
