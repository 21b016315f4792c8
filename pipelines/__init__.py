"""TOML recipes, installed as the package data ``mov3d.pipelines`` (see mov3d/config.py)."""
