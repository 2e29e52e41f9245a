"""The one Markdown table writer of every report (evaluation, model card, benchmarks, bag tools, soak).

Pure text, no dependencies. A table is a header row, a separator row and the body rows, each written as
``| a | b |``; the separator is ``| --- |`` per column (``| ---: |`` right-aligned, ``| :---: |`` centred,
``| :--- |`` left-aligned when an alignment is asked for). A ``|`` inside a cell would end the cell early, so it
is written escaped (``\\|``), which Markdown renders as a plain pipe; a newline inside a cell would end the
row, so it is refused.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

SEPARATORS = {None: " --- ", "": " --- ", "left": " :--- ", "right": " ---: ", "center": " :---: "}


def _cell(value: object) -> str:
    text = str(value)
    if "\n" in text or "\r" in text:
        raise ValueError(f"markdown_table: a cell cannot hold a line break, got {text!r}")
    return text.replace("|", "\\|")


def _row(cells: Iterable[object]) -> str:
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def markdown_table(header: Sequence[object], rows: Iterable[Sequence[object]],
                   align: Sequence[str | None] | None = None) -> list[str]:
    """The lines of a Markdown table: header, separator, one line per row (cells written with ``str``).

    ``align``: one of None / "left" / "right" / "center" per column (None = the renderer's default). Every
    row must have as many cells as the header; a cell holding ``|`` is escaped, one holding a line break raises
    ValueError.
    """
    width = len(header)
    if width == 0:
        raise ValueError("markdown_table: the header needs at least one column")
    aligns = [None] * width if align is None else list(align)
    if len(aligns) != width:
        raise ValueError(f"markdown_table: {len(aligns)} alignments for {width} columns")
    unknown = [a for a in aligns if a not in SEPARATORS]
    if unknown:
        raise ValueError(f"markdown_table: alignment must be left, right, center or None, got {unknown[0]!r}")
    lines = [_row(header), "|" + "|".join(SEPARATORS[a] for a in aligns) + "|"]
    for number, row in enumerate(rows, start=1):
        cells = list(row)
        if len(cells) != width:
            raise ValueError(f"markdown_table: row {number} has {len(cells)} cells, the header {width}")
        lines.append(_row(cells))
    return lines
