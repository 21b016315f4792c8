"""``python -m mov3d`` = the ``mov3d`` command."""
from mov3d.cli import app

app()
