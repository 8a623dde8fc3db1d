"""Links of a report: every relative link and image of a markdown file must name a file or
folder that exists (the check the test files of every stage apply to their report.md)."""

import pathlib
import re

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def broken_links(markdown: str, base: pathlib.Path) -> list[str]:
    """Relative targets in ``markdown`` that do not resolve under folder ``base``."""
    out = []
    for target in LINK.findall(markdown):
        if target.startswith(("#", "/")) or re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", target):
            continue
        if not (base / target.split("#", 1)[0]).exists():
            out.append(target)
    return out


def broken_report_links(folder: pathlib.Path) -> dict[str, list[str]]:
    """``{report path: its broken links}`` for every report.md under ``folder``; {} if none."""
    out = {}
    for report in sorted(pathlib.Path(folder).rglob("report.md")):
        bad = broken_links(report.read_text(), report.parent)
        if bad:
            out[str(report)] = bad
    return out


def images_in_tables(markdown: str) -> list[str]:
    """Figures that a GitHub-flavoured markdown renderer draws as a table row: a table goes on
    until a blank line, so an image on the line under its last row becomes a row of it, the
    image alone in its first cell (badges among other cells of a row are not figures).
    Rendered by markdown-it-py with tables on, as the repository's page renders them."""
    from markdown_it import MarkdownIt

    out, row = [], None
    for token in MarkdownIt("commonmark").enable("table").parse(markdown):
        if token.type == "tr_open":
            row = []
        elif token.type == "inline" and row is not None:
            row.append([c for c in token.children or [] if c.type != "text" or c.content.strip()])
        elif token.type == "tr_close":
            filled = [cell for cell in row if cell]
            if len(filled) == 1 and [c.type for c in filled[0]] == ["image"]:
                out.append(filled[0][0].attrGet("src"))
            row = None
    return out
