"""Report signatures: Ed25519 (pycryptodome) under a signing key in the meshmark home.

Why Ed25519 and not an HMAC under the master key: a report goes to people who must not hold the
master key (it opens every asset key), and an HMAC can be checked only by someone who could also
forge it. With a public-key signature the store hands out the public key
(``meshmark report public-key``) and anyone can check a report, with meshmark or with OpenSSL.

What is signed: the report's bytes up to and including the newline before its last line, which is
the signature line ``<!-- meshmark-signature ed25519 key=<fingerprint> sig=<base64> -->``. So the
signed bytes are ``head -n -1 report.html``; nothing is re-serialised or normalised on either side.
The key file ``<home>/report-signing.pem`` (PKCS#8 PEM) is created 0600 on first use and refused
when the group or others can read it, like the master key.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

from Crypto.PublicKey import ECC
from Crypto.Signature import eddsa

from meshmark.core.errors import MeshmarkError

KEY_FILE = "report-signing.pem"
SIGNATURE_PREFIX = b"<!-- meshmark-signature ed25519 "
_SIGNATURE_LINE = re.compile(
    rb"<!-- meshmark-signature ed25519 key=([0-9a-f]{16}) sig=([A-Za-z0-9+/=]{86,88}) -->\n?\Z"
)


class ReportSignatureError(MeshmarkError):
    """A report that cannot be checked at all (not a signed report, no key to check with)."""


@dataclass(frozen=True)
class Checked:
    """A report's signature check: ``valid``; the key fingerprint it names; why not, if not."""

    valid: bool
    key_id: str
    reason: str = ""


def key_id(public_key: ECC.EccKey) -> str:
    """16 hex digits of SHA-256 of the raw public key: what a report names its key by."""
    return hashlib.sha256(public_key.export_key(format="raw")).hexdigest()[:16]


def signing_key(home: Path) -> ECC.EccKey:
    """The home's signing key, created 0600 (never overwritten) if it does not exist yet."""
    path = Path(home) / KEY_FILE
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        key = ECC.generate(curve="ed25519")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # another process created it first: use theirs
            return _read_key(path)
        except OSError as exc:
            raise MeshmarkError(
                f"cannot create the report signing key: {exc.strerror}", str(path)
            ) from None
        try:
            os.write(fd, key.export_key(format="PEM").encode("ascii"))
            os.fsync(fd)
        finally:
            os.close(fd)
        return key
    return _read_key(path)


def _read_key(path: Path) -> ECC.EccKey:
    try:
        mode = path.stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise MeshmarkError(
                f"report signing key is readable by others (mode {stat.S_IMODE(mode):o}): "
                "chmod 600 it",
                str(path),
            )
        return ECC.import_key(path.read_text(encoding="ascii"))
    except OSError as exc:
        raise MeshmarkError(
            f"cannot read the report signing key: {exc.strerror}", str(path)
        ) from None
    except ValueError:
        raise MeshmarkError("not an Ed25519 key file", str(path)) from None


def public_key(home: Path) -> ECC.EccKey:
    """The public half of the home's signing key (created if missing)."""
    return signing_key(home).public_key()


def public_key_pem(home: Path) -> str:
    """The home's public key as PEM (SubjectPublicKeyInfo), for whoever checks reports."""
    return public_key(home).export_key(format="PEM") + "\n"


def load_public_key(path: Path) -> ECC.EccKey:
    """A public key exported by ``meshmark report public-key``."""
    from meshmark.pipeline.files import read_small_regular_file

    pem = read_small_regular_file(path, "public key", 64 << 10)  # a FIFO would hang
    try:
        key = ECC.import_key(pem.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        raise MeshmarkError("not an Ed25519 public key (PEM)", str(path)) from None
    if key.curve != "Ed25519":
        raise MeshmarkError(f"not an Ed25519 key (curve {key.curve})", str(path))
    return key.public_key()


def sign(body: bytes, key: ECC.EccKey) -> bytes:
    """``body`` (ending in a newline) with its signature line appended."""
    if not body.endswith(b"\n"):
        body += b"\n"
    signature = eddsa.new(key, "rfc8032").sign(body)
    line = (
        SIGNATURE_PREFIX
        + b"key="
        + key_id(key.public_key()).encode("ascii")
        + b" sig="
        + base64.b64encode(signature)
        + b" -->\n"
    )
    return body + line


def split(document: bytes) -> tuple[bytes, str, bytes]:
    """(signed bytes, key fingerprint, signature) of a signed report; ReportSignatureError if
    its last line is not a signature line."""
    start = document.rfind(b"\n" + SIGNATURE_PREFIX)
    if start < 0:
        raise ReportSignatureError("not a signed meshmark report (no signature line at its end)")
    found = _SIGNATURE_LINE.match(document, start + 1)
    if found is None:
        raise ReportSignatureError("the signature line at the report's end is malformed")
    try:
        signature = base64.b64decode(found.group(2), validate=True)
    except binascii.Error:
        raise ReportSignatureError("the report's signature is not base64") from None
    return document[: start + 1], found.group(1).decode("ascii"), signature


def check(document: bytes, key: ECC.EccKey) -> Checked:
    """Whether ``document``'s signature is ``key``'s over its bytes (see the module docstring)."""
    body, named, signature = split(document)
    expected = key_id(key)
    if named != expected:
        return Checked(False, named, f"signed by key {named}, not by this key ({expected})")
    try:
        eddsa.new(key, "rfc8032").verify(body, signature)
    except ValueError:
        return Checked(False, named, "the content does not match its signature: altered")
    return Checked(True, named)
