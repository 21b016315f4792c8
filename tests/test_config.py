import pytest

from mov3d.config import load_recipe, parse_override, recipe_names
from mov3d.errors import ConfigError


def test_recipes_load_and_inherit_base():
    assert {"base", "3dmov", "demo"} <= set(recipe_names())
    r = load_recipe("3dmov")
    assert r["targets"]["objaverse"] == 180000 and r["sources"]["scannet"]["partitions"] == 4
    d = load_recipe("demo")
    assert d["sources"]["objaverse"]["points"] == 40000
    assert d["sources"]["objaverse"]["up_axis"]["stl"] == "z"  # from base


def test_overrides_and_errors(tmp_path):
    r = load_recipe("demo", ["sources.objaverse.points=5", "sources.objaverse.licenses=['cc0']",
                             "sources.toscene.variant=crowd"])
    assert r["sources"]["objaverse"]["points"] == 5 and r["sources"]["objaverse"]["licenses"] == ["cc0"]
    assert r["sources"]["toscene"]["variant"] == "crowd"
    with pytest.raises(ConfigError, match="sources.objaverse.nope"):
        load_recipe("demo", ["sources.objaverse.nope=1"])
    with pytest.raises(ConfigError, match="must be int"):
        load_recipe("demo", ["sources.objaverse.points=lots"])
    with pytest.raises(ConfigError, match="key=value"):
        parse_override("justakey")
    bad = tmp_path / "bad.toml"
    bad.write_text('[ingest]\nworkerz = 2\n')
    with pytest.raises(ConfigError, match="ingest.workerz"):
        load_recipe(str(bad))
    with pytest.raises(ConfigError, match="no recipe named"):
        load_recipe("no-such-recipe")
