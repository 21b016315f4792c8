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
