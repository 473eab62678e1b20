"""MAVLink 2 signing keys: what a key file holds, where a key comes from, a fresh one.

A signing key is 32 secret bytes. A key file (or environment variable) holds it
in one of three forms:

* 64 hexadecimal digits (surrounding whitespace ignored) -- what ``formation
  keygen --hex`` writes;
* exactly 32 raw bytes;
* ``passphrase: TEXT`` -- the key is SHA-256 of TEXT (ASCII), MAVProxy's
  derivation: ``signing key TEXT`` in MAVProxy gives the same key. This is what
  ``formation keygen`` writes by default, so the same secret works in MAVProxy.

A key file must be private: on POSIX it is refused when its group or others
have any access (``chmod 600``), as ssh refuses a private key. Errors are
``ValueError`` with one line that names the file or variable and never the key;
nothing here logs, prints or stores a key anywhere but in the returned bytes.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
import string
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from mavlink_dialect.codec import Signing
from mavlink_dialect.config_base import Model
from mavlink_dialect.generated import formation as mavlink

KEY_BYTES = 32
SigningLink = Literal["companion", "camera", "gcs"]
LINK_IDS: dict[str, int] = {"companion": 0, "camera": 1, "gcs": 2}
"""The signing link id each channel's frames carry (MAVLink: one per physical link)."""
HARMLESS_UNSIGNED = ("HEARTBEAT", "RADIO_STATUS")
"""What ``accept_unsigned`` may list: messages nothing acts on (MAVProxy takes RADIO and
RADIO_STATUS unsigned; RADIO is not in common.xml)."""
SIGNING_EPOCH_UNIX_US = 1_420_070_400_000_000
"""2015-01-01 00:00:00 UTC, the origin of MAVLink signing timestamps (10 us units)."""


class SigningConfig(Model):
    """MAVLink 2 signing of one vehicle's channels (issue 14)."""

    key_file: str | None = Field(default=None, min_length=1)
    """A file holding the key (hex, raw or 'passphrase: TEXT'), mode 0600; relative to
    the current directory."""
    key_env: str | None = Field(default=None, min_length=1)
    """An environment variable holding the key (hex or 'passphrase: TEXT')."""
    links: tuple[SigningLink, ...] = ("companion", "camera", "gcs")
    """Channels signed both ways: the companion link, the camera stream, the ground
    station link."""
    accept_unsigned: tuple[str, ...] = ("HEARTBEAT", "RADIO_STATUS")
    """Messages taken unsigned on a signed channel: only harmless ones
    (``HARMLESS_UNSIGNED``); an unsigned HEARTBEAT is read as a peer's presence, never as
    its vehicle's state."""

    @model_validator(mode="after")
    def _source(self) -> SigningConfig:
        if (self.key_file is None) == (self.key_env is None):
            raise ValueError("give one of key_file and key_env")
        for name in self.accept_unsigned:
            if name not in HARMLESS_UNSIGNED:
                raise ValueError(
                    f"accept_unsigned: {name} is not one of {', '.join(HARMLESS_UNSIGNED)} "
                    "(anything else unsigned would be acted on)"
                )
        if len(set(self.links)) != len(self.links):
            raise ValueError("links: a channel is named twice")
        return self

    def allow_unsigned_msg_ids(self) -> frozenset[int]:
        return frozenset(int(getattr(mavlink, f"MAVLINK_MSG_ID_{n}")) for n in self.accept_unsigned)

    def load_key(self) -> bytes:
        """The key, from its file or variable (``ValueError``, one line, when refused)."""
        if self.key_file is not None:
            return load_key_file(Path(self.key_file))
        assert self.key_env is not None
        return load_key_env(self.key_env)


def is_loopback(host: str) -> bool:
    """Does ``host`` name this machine only (127.0.0.0/8, ::1, localhost)?"""
    return host in ("localhost", "::1") or host.startswith("127.")


def exposure_warning(
    who: str,
    what: str,
    host: str,
    signing: SigningConfig | None,
    link: SigningLink,
    harm: str | None = None,
) -> str | None:
    """The one-line warning for an endpoint bound beyond loopback without signing;
    ``harm``: what a stranger can do through it (by default: command the vehicle through
    a companion link, feed an endpoint through another)."""
    if is_loopback(host) or (signing is not None and link in signing.links):
        return None
    harm = harm or ("command the vehicle" if link == "companion" else "feed it")
    return (
        f"warning: {who}'s {what} binds {host} unsigned: anyone who reaches it can "
        f"{harm} (see signing)"
    )


def signing_timestamp(unix_us: int) -> int:
    """A wall-clock (or simulated) time as a signing timestamp: 10 us since 2015."""
    return max(0, (unix_us - SIGNING_EPOCH_UNIX_US) // 10)


PASSPHRASE_PREFIX = "passphrase:"
_HEX = frozenset(string.hexdigits)


def parse_key(data: bytes, where: str) -> bytes:
    """The 32-byte key ``data`` holds (hex, raw or passphrase); ``where`` names its
    source in the error."""
    text: str | None
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        text = None
    if text is not None:
        if text.startswith(PASSPHRASE_PREFIX):
            passphrase = text[len(PASSPHRASE_PREFIX) :].strip()
            if not passphrase or not passphrase.isprintable():
                raise ValueError(f"{where}: an empty or unprintable passphrase")
            return hashlib.sha256(passphrase.encode("ascii")).digest()
        if len(text) == 2 * KEY_BYTES and set(text) <= _HEX:
            return bytes.fromhex(text)
    if len(data) == KEY_BYTES:
        return bytes(data)
    raise ValueError(
        f"{where}: not a signing key (64 hex digits, 32 raw bytes or 'passphrase: TEXT')"
    )


def load_key_file(path: Path) -> bytes:
    """The key in ``path``; refused if missing, unreadable, open to others or malformed."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ValueError(f"signing key file {path}: no such file") from None
    except OSError as exc:
        raise ValueError(f"signing key file {path}: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"signing key file {path}: not a regular file")
    if os.name == "posix" and info.st_mode & 0o077:
        mode = stat.S_IMODE(info.st_mode)
        raise ValueError(
            f"signing key file {path}: group or others may access it (mode {mode:04o}); "
            f"chmod 600 {path}"
        )
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"signing key file {path}: {exc.strerror}") from None
    return parse_key(data, f"signing key file {path}")


def load_key_env(name: str, environ: Mapping[str, str] | None = None) -> bytes:
    """The key in environment variable ``name`` (hex or passphrase form)."""
    env = os.environ if environ is None else environ
    value = env.get(name)
    if value is None or not value.strip():
        raise ValueError(f"signing key variable {name}: not set")
    return parse_key(value.encode("utf-8", "surrogateescape"), f"signing key variable {name}")


def new_passphrase() -> str:
    """A fresh random passphrase (256 bits of randomness)."""
    return secrets.token_urlsafe(KEY_BYTES)


def write_new_key(path: Path, hex_key: bool = False) -> bytes:
    """Create ``path`` (mode 0600, refused if it exists) holding a fresh key: a
    passphrase line (MAVProxy's form), or 64 hex digits with ``hex_key``. Returns the
    key's bytes."""
    if hex_key:
        key = secrets.token_bytes(KEY_BYTES)
        text = key.hex()
    else:
        passphrase = new_passphrase()
        key = hashlib.sha256(passphrase.encode("ascii")).digest()
        text = f"{PASSPHRASE_PREFIX} {passphrase}"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ValueError(f"{path}: exists (a key is never overwritten)") from None
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror}") from None
    with os.fdopen(fd, "w", encoding="ascii") as out:
        out.write(text + "\n")
    os.chmod(path, 0o600)  # whatever the umask did
    return key


def link_signing(
    config: SigningConfig | None,
    key: bytes | None,
    link: SigningLink,
    initial_timestamp: int,
    refused_systems: frozenset[int] = frozenset(),
) -> Signing | None:
    """The codec's signing of one channel: None when the channel is not signed. Frames of
    the companion and camera channels must carry their channel's link id (both ends are
    this project's); a ground station picks its own."""
    if config is None or link not in config.links:
        return None
    if key is None:
        raise ValueError(f"the {link} channel is signed but no key was loaded")
    return Signing(
        secret_key=key,
        link_id=LINK_IDS[link],
        initial_timestamp=initial_timestamp,
        allow_unsigned_msg_ids=config.allow_unsigned_msg_ids(),
        peer_link_id=None if link == "gcs" else LINK_IDS[link],
        refused_systems=refused_systems,
    )
