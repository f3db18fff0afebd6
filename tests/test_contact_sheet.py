"""The contact sheet of a bank (``airdet classes show``, the console's supports picture) stays a picture's size
whatever the bank holds."""
import numpy as np
from PIL import Image

from airdet.classes.contact_sheet import MAX_COLS, MAX_ROWS, contact_sheet
from airdet.classes.entries import BankEntry, SupportCrops


def test_a_huge_bank_draws_a_bounded_sheet(tmp_path):
    crops = SupportCrops(np.zeros((30, 8, 8, 3), np.uint8), np.tile(np.float32([1, 1, 6, 6]), (30, 1)))
    entries = [BankEntry(f"c{i}", None, 30, crops) for i in range(3 * MAX_ROWS)]
    with Image.open(contact_sheet(entries, tmp_path / "s.png", thumb=10_000)) as sheet:
        w, h = sheet.size
    assert w <= 180 + MAX_COLS * (256 + 6) + 6 and h <= 24 + MAX_ROWS * (256 + 6) + 6
