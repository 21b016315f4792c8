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
