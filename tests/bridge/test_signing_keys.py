"""MAVLink 2 signing keys: the key file's two forms, its permissions, and a key that never prints.

Real files in `tmp_path`; the CLI run in-process (`bridge.apps.cli.main`) for the operator's view:
exit 2, the field named, and the key nowhere in the output.
"""

from __future__ import annotations

import base64
import os
from pathlib import Path

import pytest
import yaml

from bridge.apps.cli import main
from bridge.backends.builtin import build_manifest
from bridge.errors import ConfigError
from bridge.mavlink.signing import (
    LinkSigning,
    SigningKey,
    configure_connection,
    link_signing_from_plan,
    parse_key_text,
    read_key_file,
    signing_timestamp,
)
from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import mission_variant

KEY = bytes(range(32))


def write_key(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text, encoding="ascii")
    path.chmod(mode)
    return path


def signed_mission(tmp_path: Path, key_text: str, *, mode: int = 0o600, require: bool = True) -> Path:
    mission = mission_variant(tmp_path, 31000)
    data = yaml.safe_load(mission.read_text())
    data["signing"] = {"key_file": "key.txt", "require": require}
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    write_key(tmp_path / "key.txt", key_text, mode)
    return mission


@pytest.mark.parametrize(
    "text",
    [
        KEY.hex(),
        KEY.hex().upper() + "\n",
        " ".join(KEY.hex()[i : i + 8] for i in range(0, 64, 8)),
        base64.b64encode(KEY).decode() + "\n",
    ],
    ids=["hex", "upper hex", "hex in groups", "Mission Planner base64"],
)
def test_key_file_forms_give_the_same_secret(tmp_path: Path, text: str) -> None:
    assert read_key_file(write_key(tmp_path / "k", text)).secret == KEY


@pytest.mark.parametrize(
    "text",
    [
        "",
        "abc",
        KEY.hex()[:-2],
        KEY.hex() + "00",
        "zz" * 32,
        base64.b64encode(KEY[:31]).decode(),
        base64.b64encode(KEY + b"x").decode(),
        "not base64 at all!",
    ],
)
def test_malformed_keys_are_refused_without_quoting_them(text: str) -> None:
    with pytest.raises(ValueError) as exc:
        parse_key_text(text)
    assert "64 hex digits" in str(exc.value)
    if text:
        assert text not in str(exc.value)


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602])
def test_key_file_others_can_read_or_write_is_refused(tmp_path: Path, mode: int) -> None:
    path = write_key(tmp_path / "k", KEY.hex(), mode)
    with pytest.raises(ConfigError) as exc:
        read_key_file(path)
    assert exc.value.field == "signing.key_file"
    assert f"{mode:04o}" in exc.value.reason and "chmod 600" in exc.value.reason
    assert KEY.hex() not in str(exc.value)


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700])
def test_owner_only_key_file_is_accepted(tmp_path: Path, mode: int) -> None:
    assert read_key_file(write_key(tmp_path / "k", KEY.hex(), mode)).secret == KEY


def test_binary_key_file_is_refused_without_quoting_it(tmp_path: Path) -> None:
    path = tmp_path / "k"
    path.write_bytes(b"\xff\xfe" + KEY)
    path.chmod(0o600)
    with pytest.raises(ConfigError) as exc:
        read_key_file(path)
    assert "not ASCII" in exc.value.reason and "\\xff" not in str(exc.value)


def test_key_never_prints() -> None:
    key = SigningKey(KEY)
    for text in (repr(key), str(key), repr(LinkSigning(key)), f"{key}"):
        assert KEY.hex() not in text and "redacted" in text
    assert len(key.fingerprint) == 8 and key.fingerprint not in KEY.hex()


def test_key_of_wrong_length_is_a_programming_error() -> None:
    with pytest.raises(ValueError):
        SigningKey(b"short")


def test_world_readable_key_file_fails_validate_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = signed_mission(tmp_path, KEY.hex(), mode=0o644)
    code = main(["validate", str(mission)])
    out, err = capsys.readouterr()
    assert code == 2
    assert "signing.key_file" in err and "readable or writable by other users" in err and "chmod 600" in err
    assert KEY.hex() not in out + err


def test_world_readable_key_file_stops_fly_before_any_socket(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Refused while the mission is resolved: no link is opened, so nothing can be armed.
    mission = signed_mission(tmp_path, KEY.hex(), mode=0o644)
    code = main(["fly", str(mission), "--swarm", "S1", "--no-live"])
    _, err = capsys.readouterr()
    assert code == 2 and "signing.key_file" in err and KEY.hex() not in err


def test_plan_carries_key_and_requirement_but_does_not_print_it(tmp_path: Path) -> None:
    plan = load_and_resolve(signed_mission(tmp_path, base64.b64encode(KEY).decode(), require=False))
    assert plan.signing_key_hex == KEY.hex() and plan.signing_required is False
    assert KEY.hex() not in repr(plan)
    signing = link_signing_from_plan(plan)
    assert signing is not None and signing.key.secret == KEY and signing.require is False


def test_unsigned_mission_has_no_link_signing(tmp_path: Path) -> None:
    assert link_signing_from_plan(load_and_resolve(mission_variant(tmp_path, 31000))) is None


def test_manifest_gives_every_simulated_vehicle_the_mission_key(tmp_path: Path) -> None:
    plan = load_and_resolve(signed_mission(tmp_path, KEY.hex()))
    manifest = build_manifest(plan)
    assert [v["signing_key_hex"] for v in manifest["vehicles"]] == [KEY.hex()] * len(plan.vehicles)
    (tmp_path / "u").mkdir()
    unsigned = build_manifest(load_and_resolve(mission_variant(tmp_path / "u", 31000)))
    assert all("signing_key_hex" not in v for v in unsigned["vehicles"])


def test_manifest_file_is_owner_only(tmp_path: Path) -> None:
    from bridge.backends.builtin import write_manifest

    path = write_manifest(build_manifest(load_and_resolve(signed_mission(tmp_path, KEY.hex()))), tmp_path / "m.json")
    assert os.stat(path).st_mode & 0o077 == 0


def test_signing_timestamp_counts_10us_since_2015() -> None:
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.5) == 150_000
    assert signing_timestamp(0.0) == 0  # a clock before 2015 never gives a negative stamp


def test_configure_connection_signs_and_refuses_unsigned(tmp_path: Path) -> None:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink2

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    try:
        conn.auto_mavlink_version(b"\xfd")
        configure_connection(conn, LinkSigning(SigningKey(KEY), require=True, link_id=3), initial_timestamp=1000)
        frame = conn.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(conn.mav)
        assert frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED and frame[-13] == 3  # link id in the signature block
        assert conn.mav.signing.timestamp == 1001  # one tick per message signed
        # A receiver with the same key accepts it; one with another key rejects it.
        good = mavlink2.MAVLink(None)
        good.signing.secret_key = KEY
        good.signing.allow_unsigned_callback = lambda *_: False
        assert good.parse_buffer(frame)[0].get_type() == "HEARTBEAT"
        bad = mavlink2.MAVLink(None)
        bad.robust_parsing = True
        bad.signing.secret_key = bytes(32)
        bad.signing.allow_unsigned_callback = lambda *_: False
        assert bad.parse_buffer(frame)[0].get_type() == "BAD_DATA"
        # Our side rejects an unsigned frame.
        unsigned = mavlink2.MAVLink(None, 1, 1).heartbeat_encode(2, 12, 0, 0, 3).pack(mavlink2.MAVLink(None, 1, 1))
        conn.mav.robust_parsing = True
        assert conn.mav.parse_buffer(unsigned)[0].get_type() == "BAD_DATA"
        assert conn.mav.signing.reject_count == 1
    finally:
        conn.close()


def test_link_id_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="link_id"):
        configure_connection(object(), LinkSigning(SigningKey(KEY), link_id=256))
