"""The real-photo set's builder: its box methods recover boxes drawn where they are known, and one build writes
both splits in the benchmark's layout. The frames here are drawn (a board warped by a known homography, dark
walkers moving over a street of one colour), so the test runs where Debian's opencv-doc is not installed."""
from __future__ import annotations

import json

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from airdet.data.real_photos import BOARD_CORNERS, build_real, chessboard_box, person_blobs  # noqa: E402

SQUARE = 24


def _board_image(shift: tuple[int, int], scale: float, size=(640, 480)) -> tuple[np.ndarray, list[float]]:
    """A 10x7-square board, warped into a grey frame; returns the frame and the board's true box (clipped)."""
    cols, rows = BOARD_CORNERS[0] + 1, BOARD_CORNERS[1] + 1
    margin = SQUARE
    board = np.full((rows * SQUARE + 2 * margin, cols * SQUARE + 2 * margin), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                board[margin + r * SQUARE:margin + (r + 1) * SQUARE, margin + c * SQUARE:margin + (c + 1) * SQUARE] = 0
    # a mild perspective: the board's right edge nearer the camera
    h, w = board.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[0, 0], [w * 1.05, -8], [w * 1.05, h + 8], [0, h]]) * scale + np.float32(shift)
    hmg = cv2.getPerspectiveTransform(src, dst)
    frame = cv2.warpPerspective(board, hmg, size, borderValue=128)
    squares = np.float32([[margin, margin], [w - margin, margin], [w - margin, h - margin], [margin, h - margin]])
    pts = cv2.perspectiveTransform(squares.reshape(-1, 1, 2), hmg).reshape(-1, 2)
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    return frame, [max(0, x0), max(0, y0), min(size[0], x1), min(size[1], y1)]


def test_chessboard_box_is_the_warped_boards_squares():
    frame, truth = _board_image((120, 90), 1.2)
    box, cut = chessboard_box(frame)
    assert not cut
    assert np.allclose(box, truth, atol=2.0)


def test_a_board_leaving_the_frame_is_boxed_by_its_visible_part():
    # the last column of squares half beyond the right edge, every inner corner still in view
    frame, truth = _board_image((322, 100), 1.2)
    box, cut = chessboard_box(frame)
    assert cut and box[2] == 640.0
    assert np.allclose(box, truth, atol=2.0)


def test_no_board_no_box():
    assert chessboard_box(np.full((240, 320), 90, np.uint8)) is None


def _street(walkers: list[tuple[int, int, int, int]], size=(320, 240)) -> np.ndarray:
    frame = np.full((size[1], size[0], 3), (120, 125, 118), np.uint8)
    for x, y, w, h in walkers:
        frame[y:y + h, x:x + w] = (30, 28, 40)
    return frame


def test_person_blobs_keep_upright_walkers_and_set_merged_ones_aside():
    background = _street([])
    frame = _street([(40, 60, 16, 50), (150, 70, 44, 48), (260, 200, 3, 3)])  # one walker, a merged pair, noise
    people, other = person_blobs(frame, background)
    assert len(people) == 1 and abs(people[0][0] - 40) <= 2 and abs(people[0][3] - 110) <= 2
    assert len(other) == 1 and abs(other[0][0] - 150) <= 2


def _samples(tmp_path):
    """A samples folder shaped like opencv-doc's: 9 board views per camera and a 200-frame street video."""
    folder = tmp_path / "samples"
    folder.mkdir()
    for camera, dx in (("left", 0), ("right", 40)):
        for i in range(1, 10):
            frame, _ = _board_image((60 + dx + 12 * i, 40 + 6 * i), 1.0 + 0.04 * i)
            cv2.imwrite(str(folder / f"{camera}{i:02d}.jpg"), frame)
    writer = cv2.VideoWriter(str(folder / "vtest.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for t in range(200):
        walkers = [(10 + t, 40, 20, 64), (300 - t, 120, 22, 70), (150, 20 + (t % 100), 14, 40)]
        writer.write(_street(walkers))
    writer.release()
    return folder


def test_build_writes_both_splits_in_the_benchmarks_layout(tmp_path):
    out = tmp_path / "real"
    record = build_real(out, _samples(tmp_path), progress=False)
    assert record["splits"] == ["real_val", "real_test"]
    for split in record["splits"]:
        test = json.loads((out / split / "test" / "instances.json").read_text())
        supports = json.loads((out / split / "supports" / "instances.json").read_text())
        names = {c["id"]: c["name"] for c in test["categories"]}
        shots = [names[a["category_id"]] for a in supports["annotations"]]
        assert shots.count("chessboard") == 5 and shots.count("person") >= 3
        assert all(a["iscrowd"] == 0 for a in supports["annotations"])  # a shot is one box, never a region
        boards = [a for a in test["annotations"] if names[a["category_id"]] == "chessboard"]
        assert len(boards) == 4  # 9 views: 5 shots, 4 queries
        assert {a["image_id"] for a in test["annotations"]} <= {im["id"] for im in test["images"]}
        for im in test["images"]:
            assert (out / split / "test" / im["file_name"]).is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert "vtest.avi" in manifest["sources"] and manifest["licence"].startswith("OpenCV sample data")
    assert (out / "contact_sheet.jpg").is_file() and (out / "stats.md").is_file()
    with pytest.raises(FileExistsError):
        build_real(out, tmp_path / "samples", progress=False)


def test_missing_samples_say_how_to_install_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="apt-get install --no-install-recommends opencv-doc"):
        build_real(tmp_path / "out", tmp_path / "nowhere", progress=False)


def test_the_cli_builds_it_and_names_a_missing_package(tmp_path, capsys):
    from airdet.cli import main

    samples = _samples(tmp_path)
    assert main(["bench", "real", "--out", str(tmp_path / "r"), "--samples", str(samples)]) == 0
    assert "real_val 9 images (4 of the board" in capsys.readouterr().out
    assert main(["bench", "real", "--out", str(tmp_path / "s"), "--samples", str(tmp_path / "none")]) == 2
    assert "apt-get install --no-install-recommends opencv-doc" in capsys.readouterr().err
