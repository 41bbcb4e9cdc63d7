"""Plain-text tables for the terminal."""

from __future__ import annotations


def aligned(header: list[str], rows: list[list[str]], left_columns: int = 1) -> str:
    """Columns padded to their widest cell, a rule under the header; the first
    ``left_columns`` columns left-aligned (names), the rest right-aligned (numbers)."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < left_columns else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )

    lines = [line(header), *(line(r) for r in rows)]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
