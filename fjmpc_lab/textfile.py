"""Reading a user's text and TOML files with bounds, before any parser sees them.

A path from the command line may be a device (``/dev/zero`` never ends), a FIFO (blocks),
a directory, a huge file, or a TOML document nested thousands deep (``tomllib`` recurses
once per level of arrays and inline tables and dies in a RecursionError). ``read_text``
and ``load_toml`` refuse each with a ``TextFileError``: one line naming the file and the
limit, which the CLI prints as ``fjmpc-lab: error: …`` with exit status 2.
"""

from __future__ import annotations

import os
import re
import stat
import sys
from pathlib import Path
from typing import Any

from fjmpc_lab.errors import FjmpcLabError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10: tomli, the same parser
    import tomli as tomllib

MAX_BYTES = 1_000_000  #: default size bound [bytes]
MAX_DEPTH = 32  #: default nesting bound: arrays, inline tables and tables inside one another


class TextFileError(FjmpcLabError, ValueError):
    """A file cannot be read as bounded text or TOML; the message is one line naming it and the limit."""

    def __init__(self, what: str, path: str | Path, reason: str) -> None:
        self.what, self.path, self.reason = what, str(path), reason
        super().__init__(f"{what} {str(path)!r}: {reason}")


def _kind(mode: int) -> str:
    kinds = (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a pipe"),
        (stat.S_ISSOCK, "a socket"),
    )
    for test, name in kinds:
        if test(mode):
            return name
    return "not a regular file"


def read_text(path: str | Path, what: str, *, max_bytes: int = MAX_BYTES) -> str:
    """The UTF-8 text of the regular file ``path`` (a leading BOM stripped), at most ``max_bytes`` bytes.

    ``what`` names the file in errors (e.g. ``"spec"``). The size is checked by ``os.stat``
    before opening and again while reading (a file that grows, or lies about its size).
    """
    limit = f"at most {max_bytes} bytes (the limit)"
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):  # before open: opening a FIFO would block
            raise TextFileError(what, path, f"must be a regular file, this is {_kind(st.st_mode)}")
        if st.st_size > max_bytes:
            raise TextFileError(what, path, f"must be {limit}, it has {st.st_size}")
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # swapped between stat and open
                raise TextFileError(what, path, "must be a regular file")
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise TextFileError(what, path, f"cannot read: {e.strerror or e}") from None
    if len(data) > max_bytes:
        raise TextFileError(what, path, f"must be {limit}, it grew past that while being read")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TextFileError(
            what, path, f"must be UTF-8 text, byte {data[e.start]:#04x} at offset {e.start} is not"
        ) from None
    return text[1:] if text.startswith("\ufeff") else text


#: per scanner state, what ends it or changes it: in TOML text, a comment, and each kind of string
_NEXT = {
    None: re.compile(r'"""|\'\'\'|["\'#\[\]{}]'),
    "#": re.compile(r"\n"),
    '"': re.compile(r'\\.|["\n]', re.DOTALL),
    '"""': re.compile(r'\\.|"""', re.DOTALL),
    "'": re.compile(r"['\n]"),  # literal strings have no escapes
    "'''": re.compile(r"'''"),
}


def bracket_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` in TOML ``text``, outside strings and comments (linear time)."""
    depth = deepest = pos = 0
    state: str | None = None  # the open string's delimiter, "#" in a comment, None in between
    while (m := _NEXT[state].search(text, pos)) is not None:
        pos, tok = m.end(), m.group()
        if state is None:
            if tok in "[{":
                depth += 1
                deepest = max(deepest, depth)
            elif tok in "]}":
                depth = max(depth - 1, 0)
            else:
                state = tok
        elif tok == state or tok == "\n":  # its delimiter, or the line end of a one-line string or comment
            state = None
    return deepest


def _data_depth(doc: Any) -> int:
    """The nesting depth of parsed tables and arrays, without recursion (dotted keys nest too)."""
    deepest, stack = 0, [(doc, 0)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(node, dict):
            stack.extend((v, d + 1) for v in node.values() if isinstance(v, (dict, list)))
        elif isinstance(node, list):
            stack.extend((v, d + 1) for v in node if isinstance(v, (dict, list)))
    return deepest


def load_toml(path: str | Path, what: str, *, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> dict[str, Any]:
    """The TOML document in ``path``, read by ``read_text`` and nested at most ``max_depth`` deep."""
    return parse_toml(read_text(path, what, max_bytes=max_bytes), what, path, max_depth=max_depth)


def parse_toml(text: str, what: str, path: str | Path, *, max_depth: int = MAX_DEPTH) -> dict[str, Any]:
    """The TOML document ``text`` (read from ``path``, named in errors), nested at most ``max_depth`` deep.

    The depth of brackets is checked on the text before ``tomllib`` parses it (its recursion
    is one frame per level), that of the parsed tables after (dotted keys and ``[a.b.c]``
    headers nest without brackets).
    """
    too_deep = f"must nest tables and arrays at most {max_depth} deep (the limit)"
    if bracket_depth(text) > max_depth:
        raise TextFileError(what, path, too_deep)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TextFileError(what, path, f"must be valid TOML: {str(e).splitlines()[0]}") from None
    except RecursionError:  # the scan above should have caught it; never a 3000-line traceback
        raise TextFileError(what, path, too_deep) from None
    if _data_depth(doc) > max_depth:
        raise TextFileError(what, path, too_deep)
    return doc


__all__ = ["MAX_BYTES", "MAX_DEPTH", "TextFileError", "bracket_depth", "load_toml", "parse_toml", "read_text"]
