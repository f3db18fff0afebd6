"""Bearer tokens for the console: generated once, stored with mode 0600, compared in constant time."""
from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import sys
from pathlib import Path

from ..images import atomic_write_bytes


def load_or_create_token(path: str | Path) -> tuple[str, bool]:
    """The token in ``path``, or a new one written there (mode 0600). Returns (token, created)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: the token file is a folder; give a file path (--token-file)")
    if path.is_file():
        if path.stat().st_mode & 0o077:  # readable by others: the token is the console's only secret
            os.chmod(path, 0o600)
            print(f"airdet serve: {path} was readable by other users; its mode is now 0600", file=sys.stderr)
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
    """Is every address that binding ``host`` listens on a loopback address? An empty host binds every interface
    (not loopback); a name counts by what it resolves to."""
    if not host:
        return False
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    import socket

    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except OSError:
        return False
    return bool(addresses) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)


LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]", "::1")


def allowed_host_names(host: str) -> set[str]:
    """The Host header names a loopback console answers (DNS rebinding: a page whose name now resolves to 127.0.0.1
    sends its own name, which is refused): the loopback names and the bound host."""
    names = set(LOOPBACK_NAMES)
    if host:
        names |= {host, f"[{host.strip('[]')}]" if ":" in host else host}
    return names


def host_name(header: str | None) -> str:
    """The name part of a Host header ("[::1]:8000" -> "[::1]", "localhost:8000" -> "localhost")."""
    header = (header or "").strip().lower()
    if header.startswith("["):
        return header[: header.find("]") + 1] if "]" in header else header
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header
