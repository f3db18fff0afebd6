"""Files airdet writes: modes whatever the umask, symbolic links written through, the console's token file."""
from __future__ import annotations

import os
import stat

import pytest

from airdet.images import atomic_write_bytes


def test_files_never_get_group_or_other_write_even_with_umask_000(tmp_path):
    old = os.umask(0)
    try:
        atomic_write_bytes(tmp_path / "bank.classes", b"x")
        atomic_write_bytes(tmp_path / "token", b"y", mode=0o600)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "bank.classes").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "token").stat().st_mode) == 0o600


def test_a_symlinked_file_is_written_through_to_its_target(tmp_path):
    target = tmp_path / "real" / "site.classes"
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / "site.classes"
    link.symlink_to(target)
    atomic_write_bytes(link, b"new")
    assert link.is_symlink() and target.read_bytes() == b"new" and link.read_bytes() == b"new"


def test_an_open_token_file_is_tightened_and_a_folder_refused(tmp_path, capsys):
    from airdet.service.auth import load_or_create_token

    path = tmp_path / "console.token"
    path.write_text("s" * 24 + "\n")
    os.chmod(path, 0o644)
    token, created = load_or_create_token(path)
    assert token == "s" * 24 and not created and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert "its mode is now 0600" in capsys.readouterr().err
    with pytest.raises(ValueError, match="the token file is a folder"):
        load_or_create_token(tmp_path)
