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


def test_config_dataclasses_read_base_toml_on_first_use_never_at_import():
    """GeoLinkConfig's and PolicyConfig's defaults are base.toml's, read when the first config is made: importing
    the model and the policy reads no recipe file (a spy on mov3d.config._read, in a fresh interpreter), and the
    first config reads base.toml once (cached)."""
    import subprocess
    import sys
    from pathlib import Path

    code = "\n".join([
        "import mov3d.config as c",
        "calls = []",
        "read = c._read",
        "c._read = lambda *a, **k: calls.append(a) or read(*a, **k)",
        "import mov3d.models, mov3d.models.geolink, mov3d.policy.rvt",
        "assert calls == [] and c._base_recipe.cache_info().currsize == 0, ('read at import', calls)",
        "from mov3d.policy.rvt import PolicyConfig",
        "from mov3d.models.geolink import GeoLinkConfig",
        "assert PolicyConfig().dim == 128 and GeoLinkConfig().embed_dim == 768 and PolicyConfig().views[0] == 'top'",
        "assert calls == [('base',)], calls",
        "print('ok')",
    ])
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_dict_config_round_trips_tuple_fields_whatever_their_default():
    """Tuple fields are found by their annotation (a recipe-backed default is a factory, not a tuple): they travel
    as JSON lists and come back as tuples; lists stay lists; unknown keys are ignored, missing keys defaulted; and
    ``recipe_values`` reads exactly the recipe-backed fields (cast) from a recipe."""
    import json
    from dataclasses import dataclass, field

    from mov3d.config import DictConfig, recipe_field

    @dataclass
    class C(DictConfig):
        views: tuple = recipe_field("policy.views", tuple)
        scale: tuple[float, ...] = (1.0, 2.0)
        names: list = field(default_factory=list)
        dim: int = recipe_field("policy.dim")

    base = load_recipe("base")
    c = C(names=["a"], dim=7)
    d = json.loads(json.dumps(c.to_dict()))
    assert d == {"views": base["policy"]["views"], "scale": [1.0, 2.0], "names": ["a"], "dim": 7}
    back = C.from_dict({**d, "from_a_newer_file": 1})
    assert back == c and isinstance(back.views, tuple) and isinstance(back.scale, tuple) and back.names == ["a"]
    assert C.from_dict({"dim": 7, "names": ["a"]}) == c
    assert C.recipe_values(load_recipe("finetune_rlbench", ["policy.dim=9"])) == {
        "views": tuple(load_recipe("finetune_rlbench")["policy"]["views"]), "dim": 9}


def test_a_record_made_before_a_key_existed_matches_it_at_its_default(tmp_path):
    """A run recorded before mov3d gained a recipe key (pretrain.encoder_every) continues when the key is at
    base.toml's default, and is refused when it is set to anything else."""
    from mov3d.store.record import ParamsChanged, check_and_record

    rec = tmp_path / "params.json"
    old = {"pretrain.lr": 5.12e-4, "inputs.shards": "/x"}
    check_and_record(rec, "pretrain", old, has_outputs=False, rebuild=False, what="the run")
    same = {**old, "pretrain.encoder_every": 0}
    assert check_and_record(rec, "pretrain", same, has_outputs=True, rebuild=False, what="the run") is False
    check_and_record(rec, "pretrain", old, has_outputs=False, rebuild=True, what="the run")  # back to the old record
    with pytest.raises(ParamsChanged, match="encoder_every"):
        check_and_record(rec, "pretrain", {**old, "pretrain.encoder_every": 250}, has_outputs=True, rebuild=False,
                         what="the run")


def test_a_run_resumes_with_another_checkpoint_interval_but_not_with_another_learning_rate(tmp_path):
    """``ckpt_every`` changes how often a run saves, not what it computes: a run with a checkpoint resumes under a
    new interval (recorded), while any other changed key is still refused, naming it."""
    import json

    from mov3d.store.record import ParamsChanged
    from mov3d.train.checkpoint import CHECKPOINT
    from mov3d.train.runs import prepare_run

    run, inputs = tmp_path / "run", {"demos": "/d", "encoder": "none"}
    assert prepare_run(run, "finetune", load_recipe("finetune_tiny"), inputs) is False  # fresh
    (run / CHECKPOINT).parent.mkdir(parents=True)
    (run / CHECKPOINT).write_bytes(b"x")
    assert prepare_run(run, "finetune", load_recipe("finetune_tiny", ["finetune.ckpt_every=10"]), inputs) is True
    assert json.loads((run / "params.json").read_text())["stages"]["finetune"]["finetune.ckpt_every"] == 10
    with pytest.raises(ParamsChanged, match="finetune.lr") as refused:
        prepare_run(run, "finetune", load_recipe("finetune_tiny", ["finetune.ckpt_every=20", "finetune.lr=0.1"]), inputs)
    assert "ckpt_every" not in str(refused.value)  # the refusal names only what changes the result
    assert (run / CHECKPOINT).exists()


def test_a_run_recorded_in_another_checkout_resumes_here_but_not_with_other_encoder_bytes(tmp_path, monkeypatch):
    """A run made in another clone records its inputs there (``OTHER/experiments/enc.safetensors``): resumed from
    this checkout, the same path below it is the same input (the record rewritten), while a file of other bytes at
    that path, or another path, is still refused."""
    import json

    from mov3d.store.record import ParamsChanged
    from mov3d.train.checkpoint import CHECKPOINT
    from mov3d.train.runs import prepare_run

    here, other = tmp_path / "here", tmp_path / "other"
    for root in (here, other):
        (root / "experiments").mkdir(parents=True)
        (root / "experiments" / "enc.safetensors").write_bytes(b"weights")
    monkeypatch.chdir(here)
    run, recipe = here / "run", load_recipe("finetune_tiny")
    prepare_run(run, "finetune", recipe, {"demos": other / "experiments", "encoder": other / "experiments/enc.safetensors"})
    (run / CHECKPOINT).parent.mkdir(parents=True)
    (run / CHECKPOINT).write_bytes(b"x")
    moved = {"demos": here / "experiments", "encoder": here / "experiments/enc.safetensors"}
    assert prepare_run(run, "finetune", recipe, moved) is True
    rec = json.loads((run / "params.json").read_text())["stages"]["finetune"]
    assert rec["inputs.encoder"] == str(here / "experiments/enc.safetensors")
    assert rec["inputs.demos"] == str(here / "experiments")
    (other / "experiments" / "enc2.safetensors").write_bytes(b"weights")
    with pytest.raises(ParamsChanged, match="inputs.encoder"):  # another file name: another input
        prepare_run(run, "finetune", recipe, {**moved, "encoder": here / "experiments/enc2.safetensors"})
    rec = json.loads((run / "params.json").read_text())
    rec["stages"]["finetune"]["inputs.encoder"] = str(other / "experiments/enc.safetensors")
    (run / "params.json").write_text(json.dumps(rec))
    (other / "experiments" / "enc.safetensors").write_bytes(b"other weights")
    with pytest.raises(ParamsChanged, match="inputs.encoder"):  # the same path, other bytes
        prepare_run(run, "finetune", recipe, moved)
