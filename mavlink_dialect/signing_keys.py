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

KEY_BYTES = 32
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
