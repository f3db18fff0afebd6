import threading
import time

from airdet.slot import FrameSlot


def test_newest_wins_and_replaced_items_are_counted():
    slot: FrameSlot[str] = FrameSlot()
    assert slot.put("a") == 1 and slot.put("b") == 2 and slot.put("c") == 3
    assert slot.take(timeout=0) == (3, "c")
    assert (slot.posted, slot.dropped) == (3, 2)
    assert slot.take(timeout=0.05) is None  # empty: times out


def test_close_wakes_a_waiting_taker_and_leaves_the_last_item_takeable():
    slot: FrameSlot[int] = FrameSlot()
    got = []
    t = threading.Thread(target=lambda: got.append(slot.take()))
    t.start()
    time.sleep(0.1)
    slot.close()
    t.join(timeout=2)
    assert not t.is_alive() and got == [None]
    slot2: FrameSlot[int] = FrameSlot()
    slot2.put(7)
    slot2.close()
    assert slot2.put(8) == 1  # discarded after close, not counted
    assert slot2.take() == (1, 7) and slot2.take() is None and slot2.closed
