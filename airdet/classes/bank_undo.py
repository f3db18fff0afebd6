"""Undo of a bank file's last change, across processes: every change written through ``airdet classes``, the
console or a ROS node keeps the bank as it was before it in ``BANK.undo`` (an empty file: there was no bank), and
``airdet classes undo BANK`` swaps the two, so a second undo redoes the change. One change deep, as the console's
undo is; the frames kept beside a bank (``BANK.frames/``) are not rewound."""

from __future__ import annotations

from pathlib import Path

from ..images import atomic_write_bytes

SUFFIX = ".undo"


def undo_path(bank: str | Path) -> Path:
    """Where the state before ``bank``'s last change is kept: ``BANK.undo`` beside it."""
    bank = Path(bank)
    return bank.with_name(bank.name + SUFFIX)


def bank_bytes(bank: str | Path) -> bytes | None:
    """The bank file's bytes as they are now (None: there is no file), read before a change."""
    try:
        return Path(bank).read_bytes()
    except FileNotFoundError:
        return None


def keep_for_undo(bank: str | Path, before: bytes | None) -> None:
    """Record ``before`` (``bank_bytes`` read before a change that has now been saved) as what undo puts back."""
    atomic_write_bytes(undo_path(bank), before or b"")


def undo_bank_file(bank: str | Path) -> tuple[list[str], list[str]]:
    """Put ``bank`` back as it was before its last change, keeping the state undone for a second undo (redo).

    Returns:
        (the classes before the undo, the classes after it); a bank that did not exist before has none after.

    Raises:
        FileNotFoundError: no change to ``bank`` was recorded (no ``BANK.undo``).
        ClassBankError: the recorded state is not a readable bank (nothing is changed).
    """
    from .bank_file import read_header

    bank, saved = Path(bank), undo_path(bank)
    if not saved.is_file():
        raise FileNotFoundError(f"nothing to undo for {bank}: {saved} not found (each change made to a bank by "
                                "`airdet classes`, the console or a ROS node keeps the state before it there)")
    restore, now = saved.read_bytes(), bank_bytes(bank)
    after = read_header(saved)["names"] if restore else []  # refused here when damaged, before anything is written
    before = read_header(bank)["names"] if now is not None else []
    if restore:
        atomic_write_bytes(bank, restore)
    elif now is not None:
        bank.unlink()  # the change undone made the bank: undone, there is none
    keep_for_undo(bank, now)
    return before, after
