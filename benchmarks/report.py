"""Fixed-width text table and Markdown of benchmark sections."""

from __future__ import annotations

from collections.abc import Iterable

from benchmarks.common import Section, format_value

RULE = "=" * 100


def _cells(section: Section) -> tuple[list[str], list[list[str]]]:
    headers = [c.header for c in section.columns]
    body = [[format_value(row.get(c.key), c.kind) for c in section.columns]
            for row in section.rows]
    return headers, body


def _status(passed: bool | None) -> str:
    return {True: "PASS", False: "FAIL", None: "n/a"}[passed]


def text_table(section: Section) -> str:
    """One section as a fixed-width table, its targets and notes."""
    lines = [RULE, f"[{section.name}] {section.title}"]
    if not section.available:
        lines.append(f"  not available: {section.reason}")
        return "\n".join(lines)
    headers, body = _cells(section)
    if headers:
        widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h)
                  for i, h in enumerate(headers)]
        lines.append("  " + "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)))
        lines.append("  " + "  ".join("-" * w for w in widths))
        for row in body:
            lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
    if section.targets:
        lines.append("  targets:")
        width = max(len(t.label) for t in section.targets)
        for t in section.targets:
            note = f"  ({t.note})" if t.note else ""
            lines.append(f"    {_status(t.passed):4}  {t.label.ljust(width)}  {t.value} "
                         f"(target {t.limit}){note}")
    for note in section.notes:
        lines.append(f"  * {note}")
    lines.append(f"  ({section.seconds:.1f} s)")
    return "\n".join(lines)


def text_report(sections: Iterable[Section], header: str) -> str:
    """The whole printed report."""
    sections = list(sections)
    parts = [header] + [text_table(s) for s in sections]
    targets = [t for s in sections for t in s.targets]
    results = [None if t.passed is None else bool(t.passed) for t in targets]  # numpy's bool too
    counts = {k: sum(r is v for r in results)
              for k, v in (("PASS", True), ("FAIL", False), ("n/a", None))}
    parts.append(RULE)
    parts.append("targets: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    return "\n".join(parts)


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def markdown(sections: Iterable[Section]) -> str:
    """Markdown tables of the sections (for the README's Performance section)."""
    out = []
    for section in sections:
        out.append(f"**{section.title}**\n")
        if not section.available:
            out.append(f"not available: {section.reason}\n")
            continue
        headers, body = _cells(section)
        out.append("| " + " | ".join(map(_md, headers)) + " |")
        out.append("|" + "---|" * len(headers))
        out += ["| " + " | ".join(map(_md, r)) + " |" for r in body]
        out.append("")
        if section.targets:
            out.append("| target | value | limit | |")
            out.append("|---|---|---|---|")
            out += [f"| {_md(t.label)} | {_md(t.value)} | {_md(t.limit)} | "
                    f"{_status(t.passed)} |" for t in section.targets]
            out.append("")
        out += [f"- {note}" for note in section.notes]
        out.append("")
    return "\n".join(out)
