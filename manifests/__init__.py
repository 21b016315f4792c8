"""Checked-in manifest schemas and ID lists, installed as the package data ``mov3d.manifests``."""
