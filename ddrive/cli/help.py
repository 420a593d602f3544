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

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        """``[OPTIONS] RUN`` (``[RUN...]`` when optional and repeatable), never ``{RUN}``."""
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if isinstance(param, TyperArgument):
                pieces.append(argument_name(param) if param.required else f"[{argument_name(param)}]")
        return pieces

    def format_options(self, ctx: Any, formatter: Any) -> None:
        sections: dict[str, list[tuple[str, str]]] = {}
        arguments = []
        for param in self.get_params(ctx):
            if not isinstance(param, TyperArgument) and param.metavar is None and not getattr(param, "is_flag", False):
                param.metavar = readable_type(param, ctx)
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if isinstance(param, TyperArgument):
                arguments.append((argument_name(param), record[1]))  # the name alone, without a Python type
                continue
            sections.setdefault(getattr(param, "rich_help_panel", None) or "Options", []).append(record)
        for name, records in ([("Arguments", arguments)] if arguments else []) + list(sections.items()):
            with formatter.section(name):
                write_definitions(formatter, records)


TYPE_WORDS = {"int": "INTEGER", "float": "NUMBER", "str": "TEXT", "path": "PATH", "file": "FILE", "directory": "FOLDER"}
"""A value's Python type as its help page names it."""


def readable_type(param: Any, ctx: Any) -> str:
    """An option's value as a user reads it: INTEGER, NUMBER, TEXT, PATH, or its choices [U|Omega]."""
    label = param.display_type(ctx).strip("<>")
    if label.startswith("list[") and label.endswith("]"):  # a repeatable option: one value at a time
        label = label[5:-1]
    return f"[{label}]" if "|" in label else TYPE_WORDS.get(label, label.upper())


def argument_name(param: Any) -> str:
    """``RUN``, or ``RUN...`` for an argument that takes several."""
    name = param.metavar or param.name.upper()
    return name if param.nargs == 1 or name.endswith("...") else f"{name}..."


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
