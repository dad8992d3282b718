"""``.. smpc-cli::``: the reference of every ``smpc`` command, generated from the argparse parser.

The directive walks the parser named by the ``smpc_cli_parser`` setting (``"module:function"``)
and writes, for each leaf command, its usage line, its description and a table of its arguments
(names, default, choices, help). Nothing is written by hand, so the page cannot drift from the CLI.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any, Iterator

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles


def load_parser(target: str) -> argparse.ArgumentParser:
    """The parser built by ``"module:function"``."""
    module, _, func = target.partition(":")
    return getattr(importlib.import_module(module), func)()


def leaf_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """``(("mc", "run"), parser)`` for every command that has no subcommands, in definition order."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
        return
    for action in subs:
        for name, sub in action.choices.items():
            yield from leaf_commands(sub, prefix + (name,))


def _help_of(parser: argparse.ArgumentParser, path: tuple[str, ...], root: argparse.ArgumentParser) -> str:
    """The one-line ``help=`` the command was registered with (its parent's subparser choice)."""
    node = root
    for name in path[:-1]:
        node = next(a for a in node._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    action = next(a for a in node._actions if isinstance(a, argparse._SubParsersAction))
    return next((c.help for c in action._choices_actions if c.dest == path[-1]), "") or ""


def _escape(text: str) -> str:
    return " ".join(str(text).split()).replace("\\", "\\\\").replace("*", "\\*").replace("`", "\\`").replace("_", "\\_").replace("|", "\\|")


def argument_rows(parser: argparse.ArgumentParser) -> list[tuple[str, str, str]]:
    """``(names, default/choices, help)`` of each argument but ``-h`` (the middle one already in reST)."""
    rows = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        names = ", ".join(a.option_strings) if a.option_strings else (a.metavar or a.dest)
        if a.option_strings and a.nargs != 0:
            names += f" {a.metavar or a.dest.upper()}"
        extra = []
        if a.choices is not None:
            extra.append("one of " + ", ".join(f"``{c}``" for c in a.choices))
        if a.required and a.option_strings:
            extra.append("required")
        elif a.default not in (None, False, [], argparse.SUPPRESS) and a.nargs != 0:
            extra.append(f"default ``{a.default}``")
        helptext = (a.help or "").replace("%(default)s", str(a.default))
        rows.append((names, "; ".join(extra), helptext))
    return rows


def command_rst(path: tuple[str, ...], parser: argparse.ArgumentParser, root: argparse.ArgumentParser) -> list[str]:
    """reStructuredText of one command: section, summary, usage, description, argument table."""
    title = "smpc " + " ".join(path)
    lines = [title, "-" * len(title), ""]
    summary = _help_of(parser, path, root) if path else ""
    if summary:
        lines += [_escape(summary[0].upper() + summary[1:]) + ".", ""]
    usage = parser.format_usage().replace("usage: ", "", 1).strip()
    lines += ["::", "", *("    " + ln for ln in usage.splitlines()), ""]
    if parser.description and parser.description != summary:
        lines += [_escape(parser.description), ""]
    rows = argument_rows(parser)
    if rows:
        lines += [".. list-table::", "   :header-rows: 1", "   :widths: 30 25 45", "",
                  "   * - argument", "     - default / choices", "     - meaning"]
        for names, extra, helptext in rows:
            lines += [f"   * - ``{names}``", f"     - {extra or ' '}", f"     - {_escape(helptext) or ' '}"]
        lines.append("")
    return lines


class SmpcCliDirective(SphinxDirective):
    """Insert the generated reference of every command."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        root = load_parser(self.config.smpc_cli_parser)
        text: list[str] = []
        for path, parser in leaf_commands(root):
            text += command_rst(path, parser, root)
        container = nodes.section()
        nested_parse_with_titles(self.state, StringList(text, source="smpc-cli"), container)
        return container.children


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_config_value("smpc_cli_parser", "smpc_cli:build_parser", "env")
    app.add_directive("smpc-cli", SmpcCliDirective)
    return {"parallel_read_safe": True, "version": "1"}
