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
