"""The analyses' LaTeX tables: escaping and shape checks."""

import pytest

from wizard_core.evaluate.tables import tex_escape, tex_tabular


def test_cells_are_escaped_and_rows_ended():
    tex = tex_tabular(["Task", "Gain"], [["libero_goal/00", "20.0%"], ["a & b", "-"]])
    assert tex.splitlines() == [r"\begin{tabular}{lc}", r"\toprule", r"Task & Gain \\", r"\midrule",
                                r"libero\_goal/00 & 20.0\% \\", r"a \& b & - \\", r"\bottomrule", r"\end{tabular}"]
    assert tex_escape(r"x_{1}\$") == r"x\_\{1\}\textbackslash{}\$"


def test_a_row_or_align_of_the_wrong_width_is_an_error():
    with pytest.raises(ValueError, match="has 1 cells, the header 2"):
        tex_tabular(["a", "b"], [["x"]])
    with pytest.raises(ValueError, match="align 'lcc' has 3 columns"):
        tex_tabular(["a", "b"], [], align="lcc")
