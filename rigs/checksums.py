"""Checksums of washlab's own JSON outputs: a file carries the sha256 of its content, and
the stage that reads it checks it.

Cycle files (`<name>.cycle.json`, written by the average stage) and fit files
(`<component>.fit.json`, the fit stage's) are plain JSON that a user can open and edit.
A hand-edited or damaged file would otherwise be read without a word (a cycle whose forces
were multiplied by 1000 fits happily), so each carries one more field,

    "checksum": "sha256:<64 hex digits>",

the sha256 of the canonical JSON of every other field: keys sorted, no whitespace, floats
as Python's shortest round-trip repr, UTF-8. It lives inside the file (a user moving or
renaming files moves it too) and does not depend on the indentation or key order the file
was written with, only on its content. `with_checksum(doc)` gives the document to write;
`verify_checksum(doc, path, writer)` checks one read back: a mismatch is a
`ChecksumMismatch` (a RecordingError, exit 2) naming the file; a file without the field
(written before washlab wrote checksums, or by another tool) is read as it is, with an
`UncheckedFileWarning` naming it.
"""
from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import json_default

FIELD = "checksum"
ALGORITHM = "sha256"

__all__ = ["FIELD", "ChecksumMismatch", "UncheckedFileWarning", "content_checksum",
           "with_checksum", "verify_checksum"]


class ChecksumMismatch(RecordingError):
    """A washlab output whose content is not what the stage that wrote it wrote."""


class UncheckedFileWarning(UserWarning):
    """A washlab output without a checksum (older than checksums): read unchecked."""


def content_checksum(doc: dict[str, Any]) -> str:
    """`"sha256:<hex>"` of the canonical JSON of `doc` without its checksum field.

    The document is first put through JSON and back, so that what is hashed is exactly
    what a reader of the written file will hash: numpy numbers become Python ones,
    tuples lists, non-string keys strings. NaN and infinity are refused (ValueError), as
    every washlab writer refuses them."""
    body = {k: v for k, v in doc.items() if k != FIELD}
    plain = json.loads(json.dumps(body, allow_nan=False, default=json_default))
    text = json.dumps(plain, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)
    return f"{ALGORITHM}:{hashlib.sha256(text.encode('utf-8')).hexdigest()}"


def with_checksum(doc: dict[str, Any]) -> dict[str, Any]:
    """`doc` with its checksum field (last), ready to be written."""
    body = {k: v for k, v in doc.items() if k != FIELD}
    return {**body, FIELD: content_checksum(body)}


def verify_checksum(doc: dict[str, Any], path: str | Path, writer: str) -> bool:
    """Check the checksum of `doc`, read from `path`; `writer` is the command that writes
    such files (named in the messages, e.g. "washlab average").

    True if it matches; False, with an UncheckedFileWarning, if the file has none (an
    older file: accepted); a ChecksumMismatch naming the file if it does not match or is
    not a checksum washlab writes."""
    path = Path(path)
    stored = doc.get(FIELD)
    if stored is None:
        warnings.warn(f"{path}: the file carries no checksum (written before washlab "
                      f"checked its files, or by another tool), so a hand edit or damage "
                      f"cannot be detected: read unchecked; rerun {writer} to write it "
                      f"with one", UncheckedFileWarning, stacklevel=2)
        return False
    if not (isinstance(stored, str) and stored.startswith(f"{ALGORITHM}:")):
        raise ChecksumMismatch(path, f"its \"{FIELD}\" field, {stored!r}, is not a "
                                     f"\"{ALGORITHM}:<hex>\" checksum: edited by hand or "
                                     f"damaged; rerun {writer} to write the file again")
    if content_checksum(doc) != stored:
        raise ChecksumMismatch(path, f"its content does not match its checksum: edited by "
                                     f"hand or damaged; rerun the stage that wrote it "
                                     f"({writer})")
    return True
