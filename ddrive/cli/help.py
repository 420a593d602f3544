"""Plain ``--help`` pages that read well in any terminal width: click's layout, which wraps help
text and never cuts an option name, with options grouped by their ``rich_help_panel`` and no
line broken inside a hyphenated word (``--log-every`` stays whole)."""

from __future__ import annotations

import textwrap
from typing import Any

from typer.core import TyperArgument, TyperCommand

COLUMN_MAX = 30
"""Option names up to this wide share a line with their help; longer ones get a line of their own."""


class PanelCommand(TyperCommand):
    """A command whose options are listed in sections, one per help panel, in the order the
    panels first appear ("Options" for options without one)."""

    def format_help_text(self, ctx: Any, formatter: Any) -> None:
        text = (self.help or "").strip()
        if text:
            formatter.write_paragraph()
            for paragraph in text.split("\n\n"):
                formatter.write(_wrap(" ".join(paragraph.split()), formatter.width - formatter.current_indent - 2, " " * (formatter.current_indent + 2)) + "\n")

    def format_options(self, ctx: Any, formatter: Any) -> None:
        sections: dict[str, list[tuple[str, str]]] = {}
        arguments = []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if isinstance(param, TyperArgument):
                arguments.append(record)
                continue
            sections.setdefault(getattr(param, "rich_help_panel", None) or "Options", []).append(record)
        for name, records in ([("Arguments", arguments)] if arguments else []) + list(sections.items()):
            with formatter.section(name):
                write_definitions(formatter, records)


def _wrap(text: str, width: int, indent: str) -> str:
    return textwrap.fill(text, width=max(width, 20), initial_indent=indent, subsequent_indent=indent, break_on_hyphens=False, break_long_words=False)


def write_definitions(formatter: Any, rows: list[tuple[str, str]]) -> None:
    """click's ``write_dl`` with hyphenated words kept whole."""
    first_width = min(max(len(name) for name, _ in rows), COLUMN_MAX) + 2
    indent = " " * formatter.current_indent
    for name, text in rows:
        formatter.write(f"{indent}{name}")
        if not text:
            formatter.write("\n")
            continue
        if len(name) <= first_width - 2:
            formatter.write(" " * (first_width - len(name)))
        else:
            formatter.write("\n" + " " * (first_width + formatter.current_indent))
        lines = textwrap.wrap(text, width=max(formatter.width - first_width - formatter.current_indent, 20), break_on_hyphens=False, break_long_words=False)
        formatter.write(lines[0] + "\n")
        for line in lines[1:]:
            formatter.write(" " * (first_width + formatter.current_indent) + line + "\n")
