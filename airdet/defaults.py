"""Defaults that several front-ends share, declared once (no imports, so the CLI's parsers read them without
loading torch).

Two score thresholds differ on purpose: detections are *reported and drawn* from ``SCORE_THRESHOLD`` (the API, the
CLI, the console, the ROS node, the stream and the tracker), while COCO evaluation keeps every detection down to
``EVAL_SCORE_THRESHOLD`` (``model.head.score_threshold``, ``airdet eval``), because AP integrates precision over
all scores and a cut at 0.3 would remove the low end of every precision-recall curve.
"""

SCORE_THRESHOLD = 0.3
EVAL_SCORE_THRESHOLD = 0.05

# The most shots a class keeps when shots are appended to it (Detector.add_shots): GLR weighs every shot, and a
# prototype of more views costs nothing at detection, but each encoding runs the backbone on all of them.
MAX_SHOTS = 10
