from pathlib import Path

from mov3d.docs_cli import cli_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_cli_reference_is_current():
    assert (ROOT / "docs" / "cli.md").read_text() == cli_markdown(), "regenerate with: make docs"


def test_readme_names_the_two_commands_and_docs_exist():
    text = (ROOT / "README.md").read_text()
    assert "make demo" in text and "make test" in text
    for link in ("docs/architecture.md", "docs/data-formats.md", "docs/cameras.md", "docs/reproducing.md",
                 "docs/policy.md", "docs/cli.md", "docs/images/demo_views.png"):
        assert (ROOT / link).exists(), link


def test_every_experiment_command_in_results_md_is_a_make_target_with_real_recipes():
    import re
    import shutil
    import subprocess

    import pytest

    if shutil.which("make") is None:
        pytest.fail("make is not installed (the README's commands need it)")
    text = (ROOT / "docs" / "results.md").read_text()
    targets = sorted(set(re.findall(r"make (exp-[a-z0-9-]+)", text)))
    assert len(targets) >= 10, targets
    for t in targets:  # a dry run: the target exists and every recipe it names ships in pipelines/
        out = subprocess.run(["make", "-n", "-o", ".venv/bin/.mov3d-installed", t, "EXP=/nonexistent"], cwd=ROOT,
                             capture_output=True, text=True)
        assert out.returncode == 0, (t, out.stderr)
        for name in re.findall(r"--config (\S+)", out.stdout):
            assert (ROOT / "pipelines" / f"{name}.toml").exists(), (t, name)


def test_readme_cli_table_lists_every_command():
    import typer.main

    from mov3d.cli import app

    table = (ROOT / "README.md").read_text().split("## The CLI at a glance", 1)[1].split("\n## ", 1)[0]

    def names(group, prefix):
        for cmd in group.registered_commands:
            yield f"{prefix}{cmd.name or cmd.callback.__name__}"
        for sub in group.registered_groups:
            yield from names(sub.typer_instance, f"{prefix}{sub.name} ")

    found = list(names(app, "mov3d "))
    assert "mov3d fetch objaverse" in found and "mov3d render" in found
    missing = [n for n in found if f"`{n}" not in table]
    assert not missing, f"README's CLI table lacks {missing}"


def test_results_page_leads_with_its_conclusions():
    """docs/results.md opens with one table of every experiment's verdict, stays short and narrow, and keeps its
    history (the pilots) on docs/pilots.md (issue 49)."""
    text = (ROOT / "docs" / "results.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 800, len(lines)
    wide = [(i, len(ln)) for i, ln in enumerate(lines, 1) if len(ln) > 120]
    assert not wide, f"lines over 120 characters (line, length): {wide}"
    assert "pilot stage" not in text.lower()
    pilot_headings = [ln for ln in lines if ln.startswith("#") and "pilot" in ln.lower()]
    assert not pilot_headings, pilot_headings
    start = next((i for i, ln in enumerate(lines[:60]) if ln.startswith("|")), None)
    assert start is not None, "no markdown table within the first 60 lines"
    table = []
    for ln in lines[start:]:
        if not ln.startswith("|"):
            break
        table.append(ln)
    assert len(table) >= 3 and set(table[1].replace("|", "").strip()) <= set("-: "), table[:2]
    rows = " ".join(table[2:]).lower()
    for words in (("meta-world",), ("perturbation", "colosseum"), ("robot",), ("probe",), ("robosuite",),
                  ("lerobot",)):
        assert any(w in rows for w in words), f"the opening table names no {' / '.join(words)} experiment"
    assert (ROOT / "docs" / "pilots.md").exists()
    assert "(pilots.md" in text, "results.md does not link docs/pilots.md"
