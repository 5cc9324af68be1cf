"""Names that become file names: the one check every such name goes through.

A variant (with the loop effects in its name), machine, scenario, recording, study or
campaign name read from a file, a database or the command line ends up in a path (`<out>/<variant>.toml`,
`<out>/<machine>__<scenario>.mcap`, `<out>/<study>.json`, ...). `safe_name` refuses a name
that could leave the output folder or be misread as a path before it reaches one.

The safe pattern, `SAFE_NAME`: 1 to 100 characters, each a letter, a digit or one of
`_ - . + : [ ] <` or a space, the first a letter, a digit, `_`, `-` or `+`, the last no
space. Why each part:

- no `/` or `\\`: a separator would put the file in another folder (`../../x` outside
  `--out`); with `.` not first, `.` and `..` are refused too;
- no leading `.`: a hidden file, and the prefix of washlab's own temporary files
  (`.NAME.PID.tmp`), which a later run may clean up;
- letters, digits, `_ - . + : [ ] <` and inner spaces only (ASCII): no quote, `*`, `?`,
  `>`, `|`, `$`, tab, newline or other control character; a space is no separator and
  other labs name their raw files with them (`run 1.tdms`, whose stem names the archive),
  but not first or last (invisible in a listing); `+` is kept for composite effect names (`bouc_wen+backlash`),
  `:` `[` `]` `<` (not first) for the variants washlab derives itself
  (`paper+loop:housing_mode`, `paper+loop:sensor_crosstalk[disp_x<-disp_z]`,
  `paper+update:modes`; docs/database.md, machine.model.effects.target_label). None of
  them is a separator on the POSIX file systems washlab runs on; `:` and `<` are no valid
  file name characters on Windows, so those variants' files could not be written there;
- at most 100 characters: washlab joins two names and a suffix into one file name
  (`<machine>__<scenario>.mcap`), which stays under the 255 bytes most file systems allow.
"""
from __future__ import annotations

import re
from pathlib import Path

from washlab.rigs.errors import RecordingError

MAX_NAME_LENGTH = 100
SAFE_NAME = re.compile(rf"[A-Za-z0-9_+\-](?:[A-Za-z0-9_.+:\[\]< \-]{{0,{MAX_NAME_LENGTH - 2}}}"
                       r"[A-Za-z0-9_.+:\[\]<\-])?")
RULE = (f"a name is 1 to {MAX_NAME_LENGTH} characters: letters, digits, '_', '-', '+', and "
        "'.', ':', '[', ']', '<' or a space after the first (a space not last)")


class UnsafeName(RecordingError):
    """A name that cannot become a file name. A `RecordingError`, so the command line
    turns it into exit status 2; `path` is the file or database the name came from."""

    def __init__(self, source: str | Path | None, what: str, name: object, reason: str):
        self.what, self.name, self.reason = what, name, reason
        super().__init__(source, f"{what} name {name!r} cannot be a file name ({reason}); {RULE}")


def safe_name(name: object, what: str, source: str | Path | None) -> str:
    """`name` unchanged if it matches `SAFE_NAME`, else `UnsafeName` naming `what` (the kind
    of name: "variant", "scenario", ...) and `source` (the file or database it came from).

    >>> safe_name("fitted-1a2b3c", "variant", "build/params.db")
    'fitted-1a2b3c'
    """
    if not isinstance(name, str):
        raise UnsafeName(source, what, name, f"not a string but {type(name).__name__}")
    if SAFE_NAME.fullmatch(name):
        return name
    if not name:
        reason = "empty"
    elif len(name) > MAX_NAME_LENGTH:
        reason = f"{len(name)} characters, more than {MAX_NAME_LENGTH}"
    else:
        bad = sorted({c for c in name if not re.fullmatch(r"[A-Za-z0-9_.+:\[\]< \-]", c)})
        reasons = [f"it starts with {name[0]!r}"] if name[0] in ".:[]< " else []
        reasons += ["it ends with a space"] if name[-1] == " " else []
        reasons += ["it holds " + ", ".join(repr(c) for c in bad)] if bad else []
        reason = " and ".join(reasons)
    raise UnsafeName(source, what, name, reason)
