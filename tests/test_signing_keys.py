"""Issue 14: signing keys -- the forms a key file holds, the refusals, ``formation keygen``."""

from __future__ import annotations

import hashlib
import os
import stat
import subprocess
from pathlib import Path

import pytest

from mavlink_dialect.signing_keys import (
    SigningConfig,
    exposure_warning,
    is_loopback,
    load_key_env,
    load_key_file,
    parse_key,
    write_new_key,
)
from tests.support.processes import FORMATION

KEY = bytes(range(32))


def private(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    path.chmod(0o600)
    return path


def test_a_key_is_hex_raw_or_a_mavproxy_passphrase(tmp_path: Path) -> None:
    assert parse_key(KEY.hex().encode() + b"\n", "k") == KEY
    assert parse_key(KEY.hex().upper().encode(), "k") == KEY
    assert parse_key(KEY, "k") == KEY  # 32 raw bytes
    # MAVProxy's `signing key TEXT`: SHA-256 of the passphrase.
    assert (
        parse_key(b"passphrase: correct horse\n", "k") == hashlib.sha256(b"correct horse").digest()
    )
    assert load_key_file(private(tmp_path / "k", KEY.hex().encode())) == KEY


@pytest.mark.parametrize(
    "data",
    [b"", b"abc", KEY.hex()[:-1].encode(), KEY.hex().encode() + b"00", b"passphrase:", KEY + b"\n"],
    ids=["empty", "short", "63-hex", "66-hex", "no-passphrase", "33-raw"],
)
def test_a_malformed_key_is_refused_in_one_line_without_the_key(data: bytes) -> None:
    with pytest.raises(ValueError, match=r"not a signing key|empty or unprintable") as caught:
        parse_key(data, "signing key file /k")
    message = str(caught.value)
    assert "\n" not in message and KEY.hex() not in message and "/k" in message


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
def test_a_key_file_others_may_read_is_refused(tmp_path: Path) -> None:
    path = private(tmp_path / "k", KEY.hex().encode())
    for mode in (0o640, 0o604, 0o620):
        path.chmod(mode)
        with pytest.raises(ValueError, match=rf"group or others may access it \(mode 0{mode:o}\)"):
            load_key_file(path)
    path.chmod(0o400)
    assert load_key_file(path) == KEY


def test_a_missing_key_file_or_variable_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no such file"):
        load_key_file(tmp_path / "absent")
    with pytest.raises(ValueError, match="not a regular file"):
        load_key_file(tmp_path)
    with pytest.raises(ValueError, match="FORMATION_KEY: not set"):
        load_key_env("FORMATION_KEY", {})
    assert load_key_env("FORMATION_KEY", {"FORMATION_KEY": KEY.hex()}) == KEY
    with pytest.raises(ValueError, match="not a signing key"):
        load_key_env("FORMATION_KEY", {"FORMATION_KEY": "xyz"})


def test_a_new_key_is_private_fresh_and_never_overwrites(tmp_path: Path) -> None:
    first = write_new_key(tmp_path / "a")
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o600
    assert (tmp_path / "a").read_text().startswith("passphrase: ")
    assert load_key_file(tmp_path / "a") == first
    assert write_new_key(tmp_path / "b") != first
    hex_key = write_new_key(tmp_path / "c", hex_key=True)
    assert (tmp_path / "c").read_text().strip() == hex_key.hex()
    with pytest.raises(ValueError, match="exists"):
        write_new_key(tmp_path / "a")
    assert load_key_file(tmp_path / "a") == first


def test_formation_keygen_writes_a_key_and_refuses_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.key"
    done = subprocess.run(
        [*FORMATION, "keygen", str(path)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    key = load_key_file(path)
    passphrase = path.read_text().split(":", 1)[1].strip()
    assert passphrase not in done.stdout + done.stderr  # the secret is never printed
    again = subprocess.run(
        [*FORMATION, "keygen", str(path)], capture_output=True, text=True, check=False
    )
    assert again.returncode == 2
    assert again.stderr.strip().count("\n") == 0 and "exists" in again.stderr
    assert load_key_file(path) == key


def test_an_endpoint_beyond_loopback_without_signing_is_warned_of_in_one_line() -> None:
    signed = SigningConfig(key_env="K", links=("companion",))
    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.5")
    assert exposure_warning("UAV 3", "link", "127.0.0.1", None, "companion") is None
    assert exposure_warning("UAV 3", "link", "0.0.0.0", signed, "companion") is None
    warning = exposure_warning("UAV 3", "link", "0.0.0.0", None, "companion")
    assert warning is not None and "\n" not in warning
    assert "UAV 3's link binds 0.0.0.0 unsigned" in warning and "command" in warning
    # Signing only the companion link leaves the camera socket exposed.
    assert exposure_warning("c", "camera socket", "0.0.0.0", signed, "camera") is not None


def test_a_signing_configuration_names_one_key_source_and_known_messages() -> None:
    with pytest.raises(ValueError, match="one of key_file and key_env"):
        SigningConfig()
    with pytest.raises(ValueError, match="one of key_file and key_env"):
        SigningConfig(key_file="a", key_env="B")
    for acted_on in ("COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "NOT_A_MESSAGE"):
        with pytest.raises(ValueError, match=f"{acted_on} is not one of HEARTBEAT, RADIO_STATUS"):
            SigningConfig(key_env="K", accept_unsigned=(acted_on,))
    with pytest.raises(ValueError, match="named twice"):
        SigningConfig(key_env="K", links=("gcs", "gcs"))
    assert SigningConfig(key_env="K").allow_unsigned_msg_ids() == {0, 109}
