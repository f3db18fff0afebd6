"""`airdet serve --tls-cert --tls-key`: the console over HTTPS (beyond loopback the token would travel in clear),
and the token shown only when it is made."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time

import httpx
import pytest

from tests.fixtures import tiny_detector


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test's self-signed certificate")
def test_the_console_serves_https_and_shows_the_token_once(tmp_path):
    _, ckpt, _ = tiny_detector(tmp_path)
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"], check=True, capture_output=True)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    token_file = tmp_path / "token"

    def start() -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "airdet.cli", "serve", "--checkpoint", str(ckpt), "--port",
                                 str(port), "--token-file", str(token_file), "--tls-cert", str(cert), "--tls-key",
                                 str(key)], env=env, stderr=subprocess.PIPE, text=True)

    for run in range(2):
        proc = start()
        r = None
        try:
            for _ in range(300):
                try:
                    r = httpx.get(f"https://127.0.0.1:{port}/health", verify=str(cert), timeout=1)
                    break
                except httpx.HTTPError:
                    time.sleep(0.1)
            assert r is not None and r.status_code == 200 and r.json()["status"] == "ok"
            with pytest.raises(httpx.HTTPError):  # plain HTTP is not served on that port
                httpx.get(f"http://127.0.0.1:{port}/health", timeout=2)
        finally:
            proc.terminate()
            err = proc.communicate(timeout=30)[1]
        token = token_file.read_text().strip()
        assert f"https://127.0.0.1:{port}/" in err
        assert (token in err) == (run == 0), err  # in the URL when made, never again
    assert subprocess.run([sys.executable, "-m", "airdet.cli", "serve", "--tls-cert", str(cert)], env=env,
                          capture_output=True, text=True).returncode == 2
