"""The station's HTTP API (FastAPI): ``create_app(settings, manager=None) -> FastAPI``."""

from station.api.app import create_app

__all__ = ["create_app"]
