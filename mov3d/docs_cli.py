"""Generate docs/cli.md from the Typer app (``python -m mov3d.docs_cli > docs/cli.md``; a test keeps it current)."""

from __future__ import annotations

import re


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
                h = re.sub(r"\s+", " ", (getattr(p, "help", None) or "")).replace("|", "\\|")
                lines.append(f"| {names} | {h} |")
            lines.append("")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(cli_markdown(), end="")
