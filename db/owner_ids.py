"""The one rule for owner ids, enforced wherever an id enters meshmark or names a folder.

An owner id is a folder name under every OUTBOX (``<out>/<owner-id>/<file>``) and an INBOX
(``<inbox>/<owner-id>/...``), so it must be a single, unambiguous, harmless path component:

* letters and digits (any script), and ``-``, ``_``, ``.``, ``@``;
* not starting with a dot (so never ``.`` or ``..``, never a hidden folder);
* at most 200 characters (the ``owners.id`` column) and 255 UTF-8 bytes (a file name);
* in Unicode NFC, so two spellings of one name are not two owners and two folders;
* no control, format (bidi overrides, zero-width) or other invisible characters: what an admin
  reads is what the id is.
"""

from __future__ import annotations

import unicodedata

from meshmark.db.errors import RegistryError

OWNER_ID_MAX_CHARS = 200
OWNER_ID_MAX_BYTES = 255
OWNER_ID_PUNCTUATION = frozenset("-_.@")
OWNER_ID_RULE = (
    "letters, digits and - _ . @, not starting with a dot, at most 200 characters, "
    "Unicode NFC, no control or bidi characters"
)


def owner_id_problem(owner_id: object) -> str | None:
    """Why ``owner_id`` is not a valid owner id, or None if it is."""
    if not isinstance(owner_id, str) or not owner_id:
        return "empty"
    if len(owner_id) > OWNER_ID_MAX_CHARS:
        return f"longer than {OWNER_ID_MAX_CHARS} characters"
    try:
        encoded = owner_id.encode("utf-8")
    except UnicodeEncodeError:
        return "not valid Unicode"
    if len(encoded) > OWNER_ID_MAX_BYTES:
        return f"longer than {OWNER_ID_MAX_BYTES} UTF-8 bytes"
    if owner_id.startswith("."):
        return "starts with a dot"
    if unicodedata.normalize("NFC", owner_id) != owner_id:
        return "not in Unicode NFC"
    for char in owner_id:
        if char in OWNER_ID_PUNCTUATION:
            continue
        if unicodedata.category(char)[0] in "LN" and char.isalnum():
            continue
        return f"contains {unicodedata.name(char, repr(char))!s} ({ascii(char)})"
    return None


def check_owner_id(owner_id: str) -> str:
    """``owner_id`` itself, or a RegistryError saying which rule it breaks."""
    problem = owner_id_problem(owner_id)
    if problem is not None:
        raise RegistryError(f"invalid owner id {ascii(owner_id)[:80]}: {problem} ({OWNER_ID_RULE})")
    return owner_id
