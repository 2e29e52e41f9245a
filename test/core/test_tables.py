"""The one Markdown table writer: header, separator, rows, alignment, and cells that would break a table."""

import pytest

from starmap_ros.core.tables import markdown_table


def test_header_separator_and_rows():
    lines = markdown_table(["name", "n"], [["car", 3], ["chair", 12.5]])
    assert lines == [
        "| name | n |",
        "| --- | --- |",
        "| car | 3 |",
        "| chair | 12.5 |",
    ]


def test_empty_cells_and_no_rows():
    assert markdown_table(["a", "b"], [["", "x"]])[2] == "|  | x |"
    assert markdown_table(["only"], []) == ["| only |", "| --- |"]


def test_alignment_markers():
    lines = markdown_table(["l", "r", "c", "d"], [[1, 2, 3, 4]], align=["left", "right", "center", None])
    assert lines[1] == "| :--- | ---: | :---: | --- |"
    with pytest.raises(ValueError, match="alignment"):
        markdown_table(["a"], [], align=["middle"])
    with pytest.raises(ValueError, match="2 alignments for 1 columns"):
        markdown_table(["a"], [], align=["left", "right"])


def test_a_pipe_in_a_cell_is_escaped():
    lines = markdown_table(["key", "value"], [["a|b", "|"]])
    assert lines[2] == r"| a\|b | \| |"
    assert markdown_table(["x|y"], [])[0] == r"| x\|y |"


def test_line_breaks_and_ragged_rows_are_refused():
    with pytest.raises(ValueError, match="line break"):
        markdown_table(["a"], [["one\ntwo"]])
    with pytest.raises(ValueError, match="row 2 has 1 cells, the header 2"):
        markdown_table(["a", "b"], [[1, 2], [3]])
    with pytest.raises(ValueError, match="at least one column"):
        markdown_table([], [])
