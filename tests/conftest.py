import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def work(tmp_path):
    from mov3d.store import WorkDir

    return WorkDir(tmp_path / "work")


@pytest.fixture
def recipe():
    from mov3d.config import load_recipe

    return load_recipe("3dmov")


@pytest.fixture(scope="session")
def demo_shards(tmp_path_factory):
    """A demo build (n=6: 20 clouds) rendered into shards of 8 samples: WorkDir."""
    from mov3d.config import load_recipe
    from mov3d.ingest.procedural import ingest_procedural
    from mov3d.render.stage import RenderSpec, run_render
    from mov3d.store import WorkDir

    work = WorkDir(tmp_path_factory.mktemp("demo-shards") / "work")
    ingest_procedural(work, load_recipe("demo"), n=6)
    run_render(work, RenderSpec(), n_val=4, shard_size=8)
    return work
