"""``mov3d.client``: the client of ``mov3d serve`` as the toolkit names it — the ``mov3d-client`` distribution
(``mov3d_client``, client/pyproject.toml; it installs alone on a robot computer) re-exported, so
``from mov3d.client import PolicyClient`` (and ``mov3d.client.wire``, the module object) work wherever mov3d is
installed."""

from mov3d_client import Action, PolicyClient, ServerError, action, wire  # noqa: F401

__all__ = ["Action", "PolicyClient", "ServerError", "action", "wire"]
