"""Real photographs in the loop: a few-shot set of real camera frames, boxed by methods that do not involve the
detector, built by one command from a Debian package (``opencv-doc``, OpenCV's sample data; never committed).

Two classes, each with a selection part and a test part that no choice has seen:

- ``chessboard`` (an instance): OpenCV's calibration views, one printed board held in front of two cameras
  (``left01-14.jpg``, ``right01-14.jpg``, 640x480, 13 views each), the board filling 28-75 % of the frame and cut by
  its edges in 13 of the 26. Boxed by the chessboard's inner corners (``cv2.findChessboardCorners``, sub-pixel)
  and the homography from the board's plane, which carries its outer squares into the frame; a cut board is boxed
  by its visible part (COCO's convention). The left camera's views are the selection part, the right camera's
  the test part. The near objects the synthetic scenes lacked until the near splits, on a real camera.
- ``person`` (a category): the walkers of ``vtest.avi`` (a street seen from a first floor, 795 frames, 768x576),
  small (median 75 px high) and often side by side. Boxed by background subtraction against the video's median
  frame and connected components; a blob that is not one upright person (two walkers merged, a person cut in two)
  is an ignored region (``iscrowd``), so a detection there counts neither way. The first half of the video is the
  selection part, the second the test part; each part's shots come from its own frames, queries every 20 frames.

    airdet bench real --out ~/.cache/airdet/real_photos      # then: airdet eval --coco OUT/real_test/test/...

The boxes are what those methods measure: a walker's box misses what the background hides (legs behind the
railing) and its shadow is not part of it. ``stats.md`` and ``contact_sheet.jpg`` beside the set show them.
"""
from __future__ import annotations

import hashlib
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..images import atomic_write_bytes, file_sha256

OPENCV_SAMPLES = Path("/usr/share/doc/opencv-doc/examples/data")
SOURCE_PACKAGE = "opencv-doc"
LICENCE = ("OpenCV sample data, BSD-3-Clause (Debian's opencv-doc: /usr/share/doc/opencv-doc/copyright); used "
           "where it is installed, never redistributed by airdet")
SPLITS = ("real_val", "real_test")
BOARD_CORNERS = (9, 6)  # inner corners of OpenCV's 10x7-square calibration board
PERSON_QUERY_STEP = 20  # frames between two query frames of the video
PERSON_SHOT_FRAMES = 6  # support frames per part, each with its largest clean walker


@dataclass
class View:
    """One image of the set: its pixels, its boxes ``[x0, y0, x1, y1]`` by class, the regions to ignore."""
    name: str
    image: np.ndarray  # [H, W, 3] uint8 RGB
    boxes: dict[str, list[list[float]]] = field(default_factory=dict)
    ignore: list[list[float]] = field(default_factory=list)  # person regions that are not one person
    cut: int = 0  # boxes cut by the frame's edge


def _cv2():
    try:
        import cv2
    except ImportError as e:  # the torch extra and the runtime extra both carry it
        raise ImportError("airdet bench real needs OpenCV: pip install 'airdet[torch]'") from e
    cv2.setNumThreads(1)
    return cv2


def chessboard_box(gray: np.ndarray) -> tuple[list[float], bool] | None:
    """The box of the calibration board's squares in one view, clipped to the frame, and whether it was cut;
    ``None`` where the corners are not all found. ``gray``: [H, W] uint8."""
    cv2 = _cv2()
    found, corners = cv2.findChessboardCorners(gray, BOARD_CORNERS)
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
    cols, rows = BOARD_CORNERS
    plane = np.array([[x, y] for y in range(rows) for x in range(cols)], np.float32)
    homography, _ = cv2.findHomography(plane, corners.reshape(-1, 2))
    # the outer squares end one square beyond the outermost inner corners
    outer = np.array([[-1, -1], [cols, -1], [cols, rows], [-1, rows]], np.float32).reshape(-1, 1, 2)
    pts = cv2.perspectiveTransform(outer, homography).reshape(-1, 2)
    h, w = gray.shape
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    cut = bool(x0 < 0 or y0 < 0 or x1 > w or y1 > h)
    return [max(0.0, float(x0)), max(0.0, float(y0)), min(float(w), float(x1)), min(float(h), float(y1))], cut


def chessboard_views(samples: Path, camera: str) -> list[View]:
    """The board's views from one camera (``left`` or ``right``), in file order."""
    cv2 = _cv2()
    views = []
    for path in sorted(samples.glob(f"{camera}[0-9][0-9].jpg")):
        bgr = cv2.imread(str(path))
        found = chessboard_box(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
        if found is None:
            continue
        box, cut = found
        views.append(View(path.name, bgr[:, :, ::-1].copy(), {"chessboard": [box]}, cut=int(cut)))
    return views


def read_video(path: Path) -> list[np.ndarray]:
    """Every frame of a video, [H, W, 3] uint8 BGR."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    if not frames:
        raise ValueError(f"{path}: no frames could be read")
    return frames


def person_blobs(frame: np.ndarray, background: np.ndarray) -> tuple[list[list[float]], list[list[float]]]:
    """Walkers in one frame: (boxes of blobs shaped like one upright person, boxes of the other moving blobs).

    ``frame``, ``background``: [H, W, 3]; the background is the video's median frame (walkers pass, the street stays).
    """
    cv2 = _cv2()
    diff = np.abs(frame.astype(np.int16) - background.astype(np.int16)).max(2)
    fg = (diff > 40).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    # a walker's limbs and a coat of the street's colour leave gaps; an upright ellipse closes them
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 13)))
    n, _, stats, _ = cv2.connectedComponentsWithStats(fg)
    people, other = [], []
    for x, y, w, h, area in stats[1:]:
        if area < 120 or h < 16:
            continue  # noise, leaves, a bag
        box = [float(x), float(y), float(x + w), float(y + h)]
        upright = 1.6 <= h / w <= 5.0 and h >= 30 and area >= 0.35 * w * h
        (people if upright else other).append(box)
    return people, other


def person_views(video: Path) -> dict[str, tuple[list[View], list[View]]]:
    """Per part (``real_val``: the video's first half, ``real_test``: its second), its query views and its shot
    views (each shot view boxes its largest upright walker, the others ignored)."""
    frames = read_video(video)
    background = np.median(np.stack(frames[::6]), axis=0).astype(np.uint8)
    half = len(frames) // 2
    parts = {}
    for split, (lo, hi) in zip(SPLITS, ((0, half), (half, len(frames)))):
        queries = []
        for i in range(lo + PERSON_QUERY_STEP // 2, hi, PERSON_QUERY_STEP):
            people, other = person_blobs(frames[i], background)
            if people:
                queries.append(View(f"vtest_{i:04d}", frames[i][:, :, ::-1].copy(), {"person": people}, other))
        # shots between the query frames, spread over the part: its walkers, never a query frame
        shots = []
        for i in np.linspace(lo + 5, hi - 5, PERSON_SHOT_FRAMES * 3).astype(int):
            if len(shots) == PERSON_SHOT_FRAMES:
                break
            if i % PERSON_QUERY_STEP == PERSON_QUERY_STEP // 2:
                i += 3
            people, other = person_blobs(frames[i], background)
            if not people:
                continue
            big = max(people, key=lambda b: (b[2] - b[0]) * (b[3] - b[1]))
            if big[3] - big[1] < 60:
                continue  # a shot the operator would box: a walker near enough to see
            shots.append(View(f"vtest_{i:04d}", frames[i][:, :, ::-1].copy(), {"person": [big]},
                              [b for b in people if b is not big] + other))
        parts[split] = (queries, shots)
    return parts


def _coco(views: list[View], categories: list[dict], folder: Path, files: dict[str, str], rel: str) -> dict:
    """Write the views' JPEGs into ``folder`` and return their COCO dict (ignored regions as ``iscrowd`` boxes of
    every category, so a detection of any class there counts neither way)."""
    images, anns = [], []
    ids = {c["name"]: c["id"] for c in categories}
    for k, v in enumerate(views):
        name = f"{k:05d}.jpg"
        buf = io.BytesIO()
        Image.fromarray(v.image).save(buf, format="JPEG", quality=92)
        atomic_write_bytes(folder / name, buf.getvalue())
        files[f"{rel}/{name}"] = hashlib.sha256(buf.getvalue()).hexdigest()
        h, w = v.image.shape[:2]
        images.append({"id": k + 1, "file_name": name, "width": w, "height": h, "source": v.name})
        regions = [(cls, b, 0) for cls, bs in v.boxes.items() for b in bs]
        regions += [(c["name"], b, 1) for b in v.ignore for c in categories]
        for cls, (x0, y0, x1, y1), crowd in regions:
            anns.append({"id": len(anns) + 1, "image_id": k + 1, "category_id": ids[cls],
                         "bbox": [round(x0, 1), round(y0, 1), round(x1 - x0, 1), round(y1 - y0, 1)],
                         "area": round((x1 - x0) * (y1 - y0), 1), "iscrowd": crowd})
    return {"images": images, "annotations": anns, "categories": categories}


def contact_sheet(views: list[View], width: int = 1280, cols: int = 6) -> Image.Image:
    """The views' thumbnails with their boxes (green) and ignored regions (grey)."""
    tw = width // cols
    th = tw * 3 // 4
    rows = -(-len(views) // cols)
    sheet = Image.new("RGB", (width, rows * th), (24, 24, 24))
    for k, v in enumerate(views):
        im = Image.fromarray(v.image)
        s = min(tw / im.width, th / im.height)
        im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))))
        draw = ImageDraw.Draw(im)
        for b in v.ignore:
            draw.rectangle([c * s for c in b], outline=(150, 150, 150))
        for bs in v.boxes.values():
            for b in bs:
                draw.rectangle([c * s for c in b], outline=(40, 230, 60), width=2)
        sheet.paste(im, ((k % cols) * tw, (k // cols) * th))
    return sheet


def build_real(out: str | Path, samples: str | Path = OPENCV_SAMPLES, progress: bool = True) -> dict:
    """Build the real-photo set into ``out``: per split, ``test/`` and ``supports/`` with their ``instances.json``,
    and ``manifest.json`` (sources with their SHA-256, licence, counts, every written file's hash).

    Raises:
        FileNotFoundError: the OpenCV samples are not installed (the message says how to install them).
        FileExistsError: ``out`` holds a built set.
        ValueError: a source yields fewer views than the protocol needs (3 shots and queries per part).
    """
    samples, out = Path(samples).expanduser(), Path(out).expanduser()
    needed = [samples / "vtest.avi", *(samples / f"{c}{i:02d}.jpg" for c in ("left", "right") for i in (1, 2))]
    missing = [p.name for p in needed if not p.is_file()]
    if missing:
        raise FileNotFoundError(
            f"the OpenCV samples are not in {samples} (no {', '.join(missing)}): install them with "
            f"'apt-get install --no-install-recommends {SOURCE_PACKAGE}', or pass --samples to a folder holding "
            f"its examples/data (apt-get download {SOURCE_PACKAGE} && dpkg-deb -x opencv-doc_*.deb DIR)")
    if (out / "manifest.json").exists():
        raise FileExistsError(f"{out / 'manifest.json'} exists; the real-photo set is built")
    t0 = time.perf_counter()
    categories = [{"id": 1, "name": "chessboard", "level": "instance"}, {"id": 2, "name": "person", "level": "category"}]
    people = person_views(samples / "vtest.avi")
    boards = {"real_val": chessboard_views(samples, "left"), "real_test": chessboard_views(samples, "right")}
    files: dict[str, str] = {}
    stats: dict = {}
    sheet_views: list[View] = []
    for split in SPLITS:
        board_views = boards[split]
        # the first, middle and last two views as the shot pool: the board at several distances and angles
        pick = sorted({0, 1, len(board_views) // 2, len(board_views) - 2, len(board_views) - 1})
        board_shots = [board_views[i] for i in pick]
        board_queries = [v for i, v in enumerate(board_views) if i not in pick]
        queries, shots = people[split]
        for what, vs in (("chessboard shots", board_shots), ("person shots", shots),
                         ("chessboard queries", board_queries), ("person queries", queries)):
            if len(vs) < 3:
                raise ValueError(f"{split}: only {len(vs)} {what} found in {samples}; need 3 or more")
        test = board_queries + queries
        # the supports' other walkers are no regions of theirs: a shot is one box
        supports = [View(v.name, v.image, v.boxes) for v in board_shots + shots]
        for part, vs in (("test", test), ("supports", supports)):
            folder = out / split / part
            folder.mkdir(parents=True, exist_ok=True)
            coco = _coco(vs, categories, folder, files, f"{split}/{part}")
            atomic_write_bytes(folder / "instances.json", json.dumps(coco).encode())
        frame_area = lambda v: v.image.shape[0] * v.image.shape[1]  # noqa: E731
        fills = [(b[2] - b[0]) * (b[3] - b[1]) / frame_area(v) for v in board_queries for b in v.boxes["chessboard"]]
        heights = [b[3] - b[1] for v in queries for b in v.boxes["person"]]
        stats[split] = {"images": len(test), "chessboard": {"queries": len(board_queries), "shots": len(board_shots),
                                                            "cut": sum(v.cut for v in board_queries),
                                                            "frame_share": [round(min(fills), 2), round(max(fills), 2)]},
                        "person": {"queries": len(queries), "shots": len(shots), "boxes": len(heights),
                                   "ignored": sum(len(v.ignore) for v in queries),
                                   "height_px": [round(min(heights)), round(float(np.median(heights))),
                                                 round(max(heights))]}}
        sheet_views += board_queries[:3] + queries[:3]
    buf = io.BytesIO()
    contact_sheet(sheet_views).save(buf, format="JPEG", quality=85)
    atomic_write_bytes(out / "contact_sheet.jpg", buf.getvalue())
    sources = {p.name: file_sha256(p)
               for p in sorted([samples / "vtest.avi", *samples.glob("left[0-9][0-9].jpg"),
                                *samples.glob("right[0-9][0-9].jpg")])}
    record = {"format": 1, "package": SOURCE_PACKAGE, "licence": LICENCE, "splits": list(SPLITS),
              "categories": categories, "stats": stats, "sources": sources, "files": files,
              "build_seconds": round(time.perf_counter() - t0, 1)}
    atomic_write_bytes(out / "stats.md", _stats_md(stats).encode())
    atomic_write_bytes(out / "manifest.json", json.dumps(record, indent=1).encode())
    return record


def _stats_md(stats: dict) -> str:
    lines = ["# The real-photo set", "", "| split | images | chessboard queries (cut) | its frame share | "
             "chessboard shots | person queries | person boxes (ignored regions) | height px min / median / max | "
             "person shots |", "|---|---|---|---|---|---|---|---|---|"]
    for split, s in stats.items():
        c, p = s["chessboard"], s["person"]
        lines.append(f"| {split} | {s['images']} | {c['queries']} ({c['cut']}) | {c['frame_share'][0]}-"
                     f"{c['frame_share'][1]} | {c['shots']} | {p['queries']} | {p['boxes']} ({p['ignored']}) | "
                     f"{' / '.join(map(str, p['height_px']))} | {p['shots']} |")
    return "\n".join(lines) + "\n"
