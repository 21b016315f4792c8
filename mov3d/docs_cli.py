"""Generate docs/cli.md from the Typer app (``python -m mov3d.docs_cli > docs/cli.md``; a test keeps it current)."""

from __future__ import annotations

import re


def shown_default(p) -> str:
    """`` [default: X]`` as ``--help`` prints it for an option whose default click shows (not already in its help):
    the value, or for a ``--x/--no-x`` flag the side it defaults to; "" otherwise."""
    help_text = getattr(p, "help", None) or ""
    if not getattr(p, "show_default", False) or "[default:" in help_text or getattr(p, "default", None) is None:
        return ""
    d = p.default
    if isinstance(d, bool):
        if not getattr(p, "secondary_opts", None) or getattr(p, "is_flag", False) and not p.secondary_opts:
            return ""
        return f" [default: {(p.opts if d else p.secondary_opts)[0].lstrip('-')}]"
    if isinstance(d, (list, tuple)) and not d:
        return ""
    return f" [default: {d}]"


def cli_markdown() -> str:
    import typer.main

    from mov3d.cli import cli

    root = typer.main.get_command(cli)
    lines = ["# mov3d command line", "", "Generated from the Typer app by `make docs` (`python -m mov3d.docs_cli`); "
             "`tests/test_docs.py` fails when it is out of date.", ""]

    stack = [(root, ["mov3d"])]
    out = []
    while stack:
        cmd, path = stack.pop(0)
        subs = getattr(cmd, "commands", None) or {}
        if path != ["mov3d"]:
            out.append((path, cmd))
        for name in sorted(subs):
            stack.append((subs[name], path + [name]))
    for path, cmd in out:
        lines.append(f"## `{' '.join(path)}`")
        lines.append("")
        lines.append(re.sub(r"\s+", " ", (cmd.help or "").strip()))
        lines.append("")
        params = [p for p in cmd.params if getattr(p, "opts", None)]
        if params and not getattr(cmd, "commands", None):
            lines.append("| option | help |")
            lines.append("|---|---|")
            for p in params:
                names = ", ".join(f"`{o}`" for o in p.opts + list(getattr(p, "secondary_opts", [])))
                if getattr(p, "param_type_name", "") == "argument":
                    names = f"`{p.name.upper()}` (argument)"
                h = re.sub(r"\s+", " ", (getattr(p, "help", None) or "") + shown_default(p)).replace("|", "\\|")
                lines.append(f"| {names} | {h} |")
            lines.append("")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(cli_markdown(), end="")
