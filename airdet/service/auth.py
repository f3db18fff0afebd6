"""Bearer tokens for the console: generated once, stored with mode 0600, compared in constant time."""
from __future__ import annotations

import hmac
import ipaddress
import secrets
from pathlib import Path

from ..images import atomic_write_bytes


def load_or_create_token(path: str | Path) -> tuple[str, bool]:
    """The token in ``path``, or a new one written there (mode 0600). Returns (token, created)."""
    path = Path(path)
    if path.is_file():
        token = path.read_text().strip()
        if len(token) < 16:
            raise ValueError(f"{path}: a token must be at least 16 characters")
        return token, False
    token = secrets.token_urlsafe(24)
    atomic_write_bytes(path, (token + "\n").encode(), mode=0o600)
    return token, True


def token_matches(header: str | None, token: str) -> bool:
    """Does an ``Authorization`` header carry ``Bearer <token>``?"""
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[len("Bearer "):].strip().encode(), token.encode())


def is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
