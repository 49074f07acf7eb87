"""fjmpc_lab.textfile: bounded reading of a user's text and TOML files, each refusal one line."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fjmpc_lab.errors import FjmpcLabError
from fjmpc_lab.textfile import TextFileError, bracket_depth, load_toml, read_text


def _file(tmp_path: Path, text: str | bytes, name: str = "f.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    return p


def _refused(path: str | Path, needle: str, **kw: int) -> str:
    with pytest.raises(TextFileError) as e:
        load_toml(path, "lesson", **kw)
    msg = str(e.value)
    assert isinstance(e.value, FjmpcLabError) and "\n" not in msg, msg
    assert msg.startswith(f"lesson {str(path)!r}: ") and needle in msg, msg
    return msg


def test_reads_utf8_and_strips_a_bom(tmp_path: Path) -> None:
    p = _file(tmp_path, "\ufeffx = 'ä'\n")
    assert read_text(p, "spec") == "x = 'ä'\n"
    assert load_toml(p, "spec") == {"x": "ä"}


def test_not_utf8_is_one_line(tmp_path: Path) -> None:
    _refused(_file(tmp_path, b'x = "\xff"\n'), "must be UTF-8 text, byte 0xff at offset 5")


def test_size_limit(tmp_path: Path) -> None:
    _refused(_file(tmp_path, "#" * 1_000_001), "must be at most 1000000 bytes (the limit), it has 1000001")
    _refused(_file(tmp_path, "x = 1\n" * 10, "small.toml"), "at most 20 bytes", max_bytes=20)
    assert load_toml(_file(tmp_path, "x = 1\n", "ok.toml"), "spec", max_bytes=6) == {"x": 1}


def test_only_regular_files(tmp_path: Path) -> None:
    _refused(tmp_path, "must be a regular file, this is a directory")
    _refused(tmp_path / "missing.toml", "cannot read: No such file or directory")
    if Path("/dev/zero").exists():  # never ends: read without a bound it was a MemoryError
        _refused("/dev/zero", "must be a regular file, this is a character device")
    if hasattr(os, "mkfifo"):  # opening it would block until a writer came
        os.mkfifo(tmp_path / "pipe")
        _refused(tmp_path / "pipe", "this is a pipe")


@pytest.mark.parametrize(
    "text",
    [
        "x = " + "[" * 3000 + "]" * 3000,  # tomllib: a RecursionError of 3000 frames
        "x = " + "{a = " * 3000 + "1" + "}" * 3000,
        "[" + "a." * 3000 + "a]\nx = 1",  # no brackets nest: the parsed tables do
        "a" + ".a" * 40 + " = 1",
    ],
)
def test_nesting_limit(tmp_path: Path, text: str) -> None:
    _refused(_file(tmp_path, text + "\n"), "must nest tables and arrays at most 32 deep (the limit)")


def test_depth_at_the_limit_and_brackets_in_strings_and_comments(tmp_path: Path) -> None:
    ok = "x = " + "[" * 32 + "]" * 32 + "\n"
    assert bracket_depth(ok) == 32 and load_toml(_file(tmp_path, ok), "spec")
    _refused(_file(tmp_path, "x = " + "[" * 33 + "]" * 33 + "\n", "deeper.toml"), "at most 32 deep")
    text = (
        'a = "[[[[ {{ \\" [[["\nb = \'[[[[[\'\nc = \'\'\'\n[[[[\n\'\'\'\nd = """\n{{{{\n"""\n'
        "e = [[1], [2]]  # [[[[[[[[\n"
    )
    assert bracket_depth(text) == 2
    assert load_toml(_file(tmp_path, text, "strings.toml"), "spec", max_depth=2)["e"] == [[1], [2]]


def test_invalid_toml_is_one_line(tmp_path: Path) -> None:
    _refused(_file(tmp_path, 'x = ["a"\n'), "must be valid TOML: ")
