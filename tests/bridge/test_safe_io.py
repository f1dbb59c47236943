"""bridge.mission.safe_io: every input file's bounded read, decode and parse."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from bridge.errors import ConfigError
from bridge.mission.safe_io import (
    decode_text,
    json_depth,
    load_json_bounded,
    load_yaml_bounded,
    read_bounded,
    short_repr,
)


def refused(call: object, *args: object, **kwargs: object) -> ConfigError:
    with pytest.raises(ConfigError) as exc:
        call(*args, **kwargs)  # type: ignore[operator]
    return exc.value


# --- read_bounded ---------------------------------------------------------------------------


def test_read_bounded_reads_a_regular_file_and_one_behind_a_symlink(tmp_path: Path) -> None:
    real = tmp_path / "a.json"
    real.write_bytes(b"{}")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert read_bounded(real, field="area.file", max_bytes=2) == b"{}"
    assert read_bounded(link, field="area.file", max_bytes=2) == b"{}"


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom", "/dev/null"])
def test_read_bounded_refuses_devices_directly_and_behind_a_symlink(tmp_path: Path, device: str) -> None:
    link = tmp_path / "innocent.yaml"
    link.symlink_to(device)
    for path in (Path(device), link):
        err = refused(read_bounded, path, field="area.file", max_bytes=100)
        assert err.field == "area.file"
        assert err.reason == f"{path} is a character device, not a regular file"


def test_read_bounded_refuses_a_fifo_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "mission.yaml"
    os.mkfifo(fifo)
    err = refused(read_bounded, fifo, field="signing.key_file", max_bytes=100)
    assert (err.field, err.reason) == ("signing.key_file", f"{fifo} is a FIFO, not a regular file")


def test_read_bounded_refuses_a_socket_and_a_directory(tmp_path: Path) -> None:
    sock_path = tmp_path / "s"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        assert (
            refused(read_bounded, sock_path, field="f", max_bytes=9).reason
            == f"{sock_path} is a socket, not a regular file"
        )
    assert (
        refused(read_bounded, tmp_path, field="f", max_bytes=9).reason
        == f"{tmp_path} is a directory, not a regular file"
    )


def test_read_bounded_refuses_a_missing_file(tmp_path: Path) -> None:
    assert refused(read_bounded, tmp_path / "no", field="f", max_bytes=9).reason == f"file not found: {tmp_path / 'no'}"


def test_read_bounded_size_cap_is_read_not_stated(tmp_path: Path) -> None:
    exact = tmp_path / "exact"
    exact.write_bytes(b"x" * 1024)
    assert len(read_bounded(exact, field="f", max_bytes=1024)) == 1024
    err = refused(read_bounded, exact, field="f", max_bytes=1023)
    assert err.reason == f"{exact} is larger than 1023 bytes"
    # /proc files report st_size 0: only the bounded read loop sees their size.
    proc = Path("/proc/self/maps")
    assert refused(read_bounded, proc, field="f", max_bytes=16).reason == f"{proc} is larger than 16 bytes"


def test_read_bounded_names_sizes_in_binary_units(tmp_path: Path) -> None:
    big = tmp_path / "big"
    big.write_bytes(b"x" * (4096 + 1))
    assert refused(read_bounded, big, field="f", max_bytes=4096).reason == f"{big} is larger than 4 KiB"


# --- decode_text ----------------------------------------------------------------------------


def test_decode_text_drops_a_bom_and_names_the_bad_byte_offset() -> None:
    assert decode_text(b"\xef\xbb\xbf{}", field="f") == "{}"
    assert decode_text("é".encode(), field="f") == "é"
    err = refused(decode_text, b"ab\xffcd", field="f")
    assert err.reason == "not UTF-8 text (undecodable byte at offset 2)"


# --- load_json_bounded ----------------------------------------------------------------------


def test_json_depth_ignores_brackets_in_strings() -> None:
    assert json_depth('["[[[", {"a": "\\"{{{"}]') == 2
    assert json_depth("") == 0
    assert json_depth("[" * 100_000 + "]" * 100_000) == 100_000


def test_load_json_refuses_deep_nesting_before_parsing() -> None:
    err = refused(load_json_bounded, "[" * 100_000 + "]" * 100_000, field="area.file")
    assert (err.field, err.reason) == ("area.file", "JSON nested 100000 deep (at most 64)")
    assert load_json_bounded("[" * 64 + "]" * 64, field="f") is not None


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('{"a": 1, "a": 2}', "JSON: duplicate key 'a'"),
        ("[NaN]", "JSON: NaN is not a number JSON allows"),
        ("[-Infinity]", "JSON: -Infinity is not a number JSON allows"),
        ("[1e400]", "JSON: number 1e400 is out of range"),
        ('{"a":\n 1,,}', "JSON syntax error at line 2, column 4: Expecting property name enclosed in double quotes"),
    ],
)
def test_load_json_refusals(text: str, reason: str) -> None:
    assert refused(load_json_bounded, text, field="f").reason == reason


def test_load_json_huge_integer_is_a_config_error() -> None:
    assert refused(load_json_bounded, "[" + "1" * 5000 + "]", field="f").reason.startswith("JSON: Exceeds the limit")


# --- load_yaml_bounded ----------------------------------------------------------------------


def alias_bomb(levels: int = 9, fan: int = 10) -> str:
    lines = ["l0: &l0 [" + ", ".join(["x"] * fan) + "]"]
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * fan) + "]")
    return "\n".join(lines) + "\n"


def test_load_yaml_refuses_an_alias_bomb_while_composing() -> None:
    err = refused(load_yaml_bounded, alias_bomb(), field="m.yaml")
    assert err.reason == "YAML expands to more than 200000 nodes (aliases counted expanded) at line 6"


def test_load_yaml_counts_aliases_expanded_against_max_nodes() -> None:
    text = "a: &a [1, 2, 3]\nb: [*a, *a]\n"  # 1 + (1 + 4) + (1 + 1 + 4 + 4) = 16 nodes expanded
    assert load_yaml_bounded(text, field="f", max_nodes=16) == {"a": [1, 2, 3], "b": [[1, 2, 3], [1, 2, 3]]}
    assert "more than 15 nodes" in refused(load_yaml_bounded, text, field="f", max_nodes=15).reason


def test_load_yaml_refuses_deep_nesting_before_recursing() -> None:
    for text in ("[" * 100_000 + "]" * 100_000, "{a: " * 100_000 + "}" * 100_000):
        assert refused(load_yaml_bounded, text, field="f").reason == "YAML nested deeper than 64 levels at line 1"
    assert load_yaml_bounded("[" * 60 + "]" * 60, field="f") is not None


def test_load_yaml_refuses_duplicate_keys_naming_key_and_line() -> None:
    text = "swarms:\n  - name: S1\n    radius_m: 0.2\n    radius_m: 500\n"
    assert refused(load_yaml_bounded, text, field="m.yaml").reason == "duplicate key 'radius_m' at line 4"


def test_load_yaml_allows_merge_overrides_and_distinct_typed_keys() -> None:
    assert load_yaml_bounded("d: &d {a: 1}\ne: {<<: *d, a: 2}\n", field="f") == {"d": {"a": 1}, "e": {"a": 2}}
    assert load_yaml_bounded("1: a\n'1': b\n", field="f") == {1: "a", "1": "b"}


def test_load_yaml_refuses_a_recursive_alias() -> None:
    assert refused(load_yaml_bounded, "a: &x [*x]\n", field="f").reason == "YAML alias *'x' refers to itself at line 1"


def test_load_yaml_syntax_error_and_unreadable_values_are_config_errors() -> None:
    err = refused(load_yaml_bounded, "a: [1, 2\n", field="f")
    assert err.reason == "YAML syntax error at line 2, column 1: expected ',' or ']', but got '<stream end>'"
    assert refused(load_yaml_bounded, "a: " + "1" * 5000, field="f").reason.startswith("YAML value cannot be read")
    assert "YAML syntax error" in refused(load_yaml_bounded, "a: 1\n---\nb: 2\n", field="f").reason


# --- short_repr -----------------------------------------------------------------------------


def test_short_repr_is_bounded_whatever_the_value() -> None:
    assert short_repr("abc") == "'abc'"
    assert short_repr("x" * 1000).endswith("...' (1000 characters)")
    assert len(short_repr("x" * 10**6)) < 120
    assert short_repr([1, "a"]) == "[1, 'a']"
    assert short_repr([1, [2]]) == "a list of 2 items"
    assert short_repr(list(range(10**6))) == "a list of 1000000 items"
    assert short_repr({"a": 1}) == "{'a': 1}"
    assert short_repr({i: i for i in range(100)}) == "a mapping of 100 keys"
    assert short_repr(10**5000) == "an integer of 16610 bits"
    assert short_repr(1.5) == "1.5"
    assert short_repr(None) == "None"
    assert short_repr(True) == "True"
    assert short_repr(object()) == "a object"


def test_short_repr_never_walks_a_shared_alias_expansion() -> None:
    row: list[object] = [0.0] * 1000
    for _ in range(12):  # 1000 ** 12 leaves if walked
        row = [row] * 1000
    assert short_repr(row) == "a list of 1000 items"
