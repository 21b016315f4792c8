import subprocess
import sys

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from mov3d.cli import cli

runner = CliRunner()


def _commands(group, prefix=()):
    import typer.main

    cmd = typer.main.get_command(group)
    out = [prefix]
    for name, sub in getattr(cmd, "commands", {}).items():
        out.append(prefix + (name,))
        for n2 in getattr(sub, "commands", {}) or {}:
            out.append(prefix + (name, n2))
    return out


@pytest.mark.parametrize("path", _commands(cli))
def test_every_command_has_complete_help(path):
    """--help of every command: exit 0, the usage line names the command, every option and argument is listed with a
    help text of its own, and the command's own description is shown."""
    import typer.main

    r = runner.invoke(cli, [*path, "--help"])
    assert r.exit_code == 0, r.output
    assert r.output.startswith("Usage: ") and " ".join(("root", *path)).replace("root", "").strip() in r.output.splitlines()[0]
    cmd = typer.main.get_command(cli)
    for name in path:
        cmd = cmd.commands[name]
    assert (cmd.help or "").strip(), f"{path}: no description"
    assert " ".join(cmd.help.split()[:4]) in " ".join(r.output.split())  # the description is printed
    for param in cmd.params:
        if param.param_type_name == "option":
            assert param.opts[0] in r.output, f"{path}: {param.opts[0]} missing from --help"
            assert param.help and param.help.strip(), f"{path}: {param.opts[0]} has no help text"
        else:
            assert param.name.upper() in r.output or param.name in r.output


def test_missing_root_is_one_clear_line(tmp_path, monkeypatch):
    monkeypatch.delenv("MOV3D_SCANNET_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    r = subprocess.run([sys.executable, "-m", "mov3d", "ingest", "scannet"], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "MOV3D_SCANNET_ROOT" in lines[0] and "--root" in lines[0]
    assert "Traceback" not in r.stderr


def test_bad_recipe_key_fails_before_work(tmp_path):
    r = runner.invoke(cli, ["ingest", "demo", "--work", str(tmp_path / "w"), "--set", "sources.objaverse.pointz=3"])
    assert r.exit_code == 2
    assert "sources.objaverse.pointz" in r.output
    assert not (tmp_path / "w" / "clouds").exists()


def test_env_work_dir_and_root_from_env(tmp_path, monkeypatch):
    from formats import binary_stl

    binary_stl(tmp_path / "objs" / "a.stl")
    monkeypatch.setenv("MOV3D_OBJAVERSE_ROOT", str(tmp_path / "objs"))
    monkeypatch.setenv("MOV3D_WORK", str(tmp_path / "envwork"))
    r = runner.invoke(cli, ["ingest", "objaverse", "--points", "500"])
    assert r.exit_code == 0, r.output
    assert pq.read_table(tmp_path / "envwork" / "manifests" / "clouds.parquet").num_rows == 1


def test_default_work_dir_is_cwd_mov3d_work_and_strict(tmp_path, monkeypatch):
    monkeypatch.delenv("MOV3D_WORK", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "objs").mkdir()
    (tmp_path / "objs" / "broken.glb").write_text("not a glb")
    r = runner.invoke(cli, ["ingest", "objaverse", "--root", "objs"])
    assert r.exit_code == 0 and "1 × parse_error" in r.output
    assert (tmp_path / "mov3d-work" / "manifests" / "failures.parquet").exists()
    r = runner.invoke(cli, ["ingest", "objaverse", "--root", "objs", "--strict", "--set", "sources.objaverse.points=7"])
    assert r.exit_code == 1


def test_unexpected_error_is_one_line_and_debug_shows_traceback(tmp_path, monkeypatch):
    import mov3d.ingest.api as api

    def boom(*a, **k):
        raise RuntimeError("kaput")

    monkeypatch.setattr(api, "run_ingest", boom)
    (tmp_path / "o").mkdir()
    r = runner.invoke(cli, ["ingest", "objaverse", "--root", str(tmp_path / "o"), "--work", str(tmp_path / "w")])
    assert r.exit_code == 1 and "error: RuntimeError: kaput" in r.output and "Traceback" not in r.output
    r = runner.invoke(cli, ["--debug", "ingest", "objaverse", "--root", str(tmp_path / "o"), "--work", str(tmp_path / "w")])
    assert isinstance(r.exception, RuntimeError)


def test_version_answers_without_a_command():
    from mov3d import __version__

    r = runner.invoke(cli, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"mov3d {__version__}"
