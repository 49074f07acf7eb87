"""Guided lessons: data files that lead through the paper's results on the lab's own session.

Modules: ``format`` (the TOML lesson format, its documentation and its checks),
``measures`` (the quantities a step measures from the session's data), ``runner`` (set up,
run, measure and judge a step on a ``LabSession``, headless). The shipped lessons are the
``*.toml`` files of this package. ``fjmpc-lab serve --lessons DIR`` reads a lecturer's own
directory once with ``use_lessons_dir``; every tab then gets those same lessons from
``lab_lessons``, and the files are not read again: a file saved (or half-saved) while
serving changes no tab.
"""

from __future__ import annotations

import threading
from pathlib import Path

from fjmpc_lab.lessons.format import (
    MAX_LESSONS,
    SHIPPED,
    Lesson,
    LessonError,
    Step,
    load_lesson,
    load_lessons,
    markdown_text,
    unique,
)
from fjmpc_lab.lessons.measures import MEASURES, MeasureError
from fjmpc_lab.lessons.runner import (
    Outcome,
    Record,
    Verdict,
    advance,
    check_setups,
    measure,
    outcome,
    run,
    run_lesson,
    run_step,
    setup,
    setup_print,
    verdict,
)

_lab_dir: Path | None = None  # set by ``fjmpc-lab serve --lessons DIR``
_lab: tuple[Lesson, ...] | None = None  # the lab's lessons as read: None until the first use
_lock = threading.Lock()  # tabs are built on worker threads


def use_lessons_dir(directory: str | Path | None) -> list[Lesson]:
    """Read the lecturer's ``directory`` with the shipped lessons, once, and keep them for the lab.

    Returns the lessons ``lab_lessons`` will give (shipped first). Raises ``LessonError``
    (nothing kept, the lessons kept before stay) if a file is not valid, the directory
    holds more than ``MAX_LESSONS`` files or an id repeats one of the shipped lessons.
    Called again, it swaps the whole set at once: tabs built after get the new lessons.
    """
    global _lab_dir, _lab
    d = None if directory is None else Path(directory)
    lessons = unique(load_lessons() + (load_lessons(d) if d is not None else []))
    with _lock:
        _lab_dir, _lab = d, tuple(lessons)
    return lessons


def lessons_dir() -> Path | None:
    """The lecturer's lesson directory given to ``serve --lessons``, or None."""
    return _lab_dir


def lab_lessons() -> list[Lesson]:
    """The lessons the lab offers: the shipped ones, then the lecturer's, as ``use_lessons_dir`` read them.

    No file is read here once they are kept (the shipped ones are read on the first call
    if ``use_lessons_dir`` was not): building a tab costs no file reads and cannot fail on
    a file changed since.
    """
    global _lab
    with _lock:
        if _lab is None:
            _lab = tuple(load_lessons())
        return list(_lab)


__all__ = [
    "MAX_LESSONS",
    "MEASURES",
    "SHIPPED",
    "Lesson",
    "LessonError",
    "MeasureError",
    "Outcome",
    "Record",
    "Step",
    "Verdict",
    "advance",
    "check_setups",
    "lab_lessons",
    "lessons_dir",
    "load_lesson",
    "load_lessons",
    "markdown_text",
    "measure",
    "outcome",
    "run",
    "run_lesson",
    "run_step",
    "setup",
    "setup_print",
    "use_lessons_dir",
    "verdict",
]
