"""The per-asset key: the secret and the synchronisation data computed from the original.

Like the paper's K, part of the key depends on the original mesh (for the default profile: the
original's canonical pose, the lattice spacing and the table of usable cells; for the paper
profile: the ES range and bucket mask). Which params a key holds is each profile's business, read
in one place per profile (``robust.read_key``, ``paper.read_key``). The key travels with the
registry, never with the model, and is stored encrypted (``meshmark.db``). Its ``repr`` never
shows the secret.
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import dataclass, field

from meshmark.core.errors import MeshmarkError
from meshmark.core.hashing import SECRET_BYTES

KEY_FORMAT = 1


@dataclass(frozen=True)
class AssetKey:
    """``secret`` 32 bytes; ``profile`` 'robust' or 'paper'; ``n_bits`` codeword length;
    ``params`` JSON-serialisable profile parameters and synchronisation data."""

    secret: bytes = field(repr=False)
    profile: str
    n_bits: int
    params: dict

    @staticmethod
    def new_secret() -> bytes:
        return os.urandom(SECRET_BYTES)

    def to_bytes(self) -> bytes:
        """Serialise for encryption at rest (the secret is inside: never log the result)."""
        body = {
            "format": KEY_FORMAT,
            "secret": base64.b64encode(self.secret).decode("ascii"),
            "profile": self.profile,
            "n_bits": self.n_bits,
            "params": self.params,
        }
        return json.dumps(body, sort_keys=True).encode("utf-8")

    @classmethod
    def from_bytes(cls, blob: bytes) -> AssetKey:
        try:
            body = json.loads(blob.decode("utf-8"))
            if body.get("format") != KEY_FORMAT:
                raise ValueError("unknown key format")
            return cls(
                base64.b64decode(body["secret"]),
                body["profile"],
                int(body["n_bits"]),
                body["params"],
            )
        except (ValueError, KeyError, UnicodeDecodeError) as exc:
            raise MeshmarkError(f"unreadable asset key ({type(exc).__name__})") from None
