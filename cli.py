"""Thin shim so `python cli.py ...` works from a checkout; the real app is mov3d.cli:app."""
from mov3d.cli import app

if __name__ == "__main__":
    app()
