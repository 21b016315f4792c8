import json
import tomllib
from pathlib import Path

import setuptools

from mov3d import SCHEMA_VERSION
from mov3d.store.manifest import CLOUDS_SCHEMA, FAILURES_SCHEMA, schema_json

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"mov3d." + p for p in setuptools.find_packages(ROOT / "mov3d")} | {"mov3d"}
    assert found | {"mov3d.pipelines", "mov3d.manifests"} == listed


def test_checked_in_schemas_are_current():
    for name, schema in (("clouds", CLOUDS_SCHEMA), ("failures", FAILURES_SCHEMA)):
        doc = json.loads((ROOT / "manifests" / f"{name}.schema.json").read_text())
        assert doc == {"schema_version": SCHEMA_VERSION, "columns": schema_json(schema)}, \
            "regenerate with: python -m mov3d.store.manifest"
