"""Generated sections of a text file (the README's tables): the text between two marker lines."""

from __future__ import annotations

from pathlib import Path

__all__ = ["replace_section"]


def replace_section(path: str | Path, begin: str, end: str, body: str) -> bool:
    """Replaces what stands between the markers ``begin`` and ``end`` in the file ``path`` with
    ``body`` (a blank line either side); whether the file changed.

    Raises:
        ValueError: the file does not hold each marker once, ``begin`` before ``end``.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{path}: expected one {begin!r} marker and, after it, one {end!r} marker")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    new = f"{head}{begin}\n\n{body}\n\n{end}{tail}"
    if new != text:
        path.write_text(new, encoding="utf-8")
    return new != text
