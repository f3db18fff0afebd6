"""The operator console: a local detection service (FastAPI) and the browser page it serves.

Built on the ``Detector`` API, the sources of ``airdet detect`` and ``airdet.visualize``; nothing below this package
imports it. ``airdet serve`` starts it (``airdet.service.server``).
"""
from __future__ import annotations

from .app import ServiceConfig, create_app

__all__ = ["ServiceConfig", "create_app"]
