"""LaTeX tables for the analyses' reports: one booktabs `tabular` from a header and rows of
cells already formatted as text, with LaTeX's special characters in the cells escaped."""

from __future__ import annotations

_ESCAPES = {"\\": r"\textbackslash{}", "%": r"\%", "_": r"\_", "&": r"\&", "#": r"\#", "$": r"\$",
            "{": r"\{", "}": r"\}"}


def tex_escape(text: str) -> str:
    return "".join(_ESCAPES.get(c, c) for c in str(text))


def tex_tabular(header: list[str], rows: list[list[str]], align: str | None = None) -> str:
    """-> `\\begin{tabular}{align} ... \\end{tabular}`; align defaults to the first column left,
    the others centred. Every row must have the header's width."""
    align = align or "l" + "c" * (len(header) - 1)
    if len(align) != len(header):
        raise ValueError(f"align {align!r} has {len(align)} columns, the header {len(header)}")
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"row {row!r} has {len(row)} cells, the header {len(header)}")
    line = lambda cells: " & ".join(tex_escape(c) for c in cells) + r" \\"  # noqa: E731
    return "\n".join([rf"\begin{{tabular}}{{{align}}}", r"\toprule", line(header), r"\midrule",
                      *(line(r) for r in rows), r"\bottomrule", r"\end{tabular}"]) + "\n"
