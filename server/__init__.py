"""armopt's service: the REST API (FastAPI), the plan store (SQLite) and the Viser viewer.

Installed as the ``armopt_server`` package; started with ``armopt serve``.
"""

from armopt_server.app import create_app, serve

__all__ = ["create_app", "serve"]
