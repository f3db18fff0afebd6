"""Defaults that several front-ends share, declared once (no imports, so the CLI's parsers read them without
loading torch).

Two score thresholds differ on purpose: detections are *reported and drawn* from ``SCORE_THRESHOLD`` (the API, the
CLI, the console, the ROS node, the stream and the tracker), while COCO evaluation keeps every detection down to
``EVAL_SCORE_THRESHOLD`` (``model.head.score_threshold``, ``airdet eval``), because AP integrates precision over
all scores and a cut at 0.3 would remove the low end of every precision-recall curve.
"""

SCORE_THRESHOLD = 0.3
EVAL_SCORE_THRESHOLD = 0.05
# The detection head's per-class NMS and its cap per image (model.head; the query-scale merge applies the same).
HEAD_NMS_THRESH = 0.5
# Rival classes (airdet.classes.rivals): a detection at IoU >= RIVAL_IOU with a higher-scoring detection of another
# class keeps RIVAL_FACTOR of its score (measured on the same-kind splits and the instance sets: docs/experiments.md)
RIVAL_FACTOR = 0.9
RIVAL_IOU = 0.5
DETECTIONS_PER_IMAGE = 100

# The most shots a class keeps when shots are appended to it (Detector.add_shots): GLR weighs every shot, and a
# prototype of more views costs nothing at detection, but each encoding runs the backbone on all of them.
MAX_SHOTS = 10

# Negatives (ClassRegistry.add_negatives): the most a class (or the shared set) keeps, the newest kept; a detection
# goes when a negative that guards its class scores the detection's own box at least as high in logits as the class,
# give or take the negative's own shortfall on the region it was marked on and NEGATIVE_LOGIT_MARGIN (the slack for
# an engine's rounding: near 1 a score's logit moves 0.5 for 0.001). NEGATIVE_IOU: how a marked box finds the
# class's detection it was marked on (benchmarks/wrong_removes.py).
MAX_NEGATIVES = 10
NEGATIVE_IOU = 0.5
NEGATIVE_LOGIT_MARGIN = 0.05
# A class's negative makes up its own shortfall on the region it was marked on (negatives.negative_offset), in full
# up to NEGATIVE_MAX_OFFSET logits: a detection then goes where the negative's lead over the class on its box is at
# least its lead on the region marked wrong, so the marked box goes whatever the two score there (on the demo
# scenes every one of 143 false boxes, 42 under 32 px among them, against 135 with the earlier caps of 0.25 and 1
# logit, for 2 more true detections lost: benchmarks/wrong_removes.py). Banks written before offsets were tagged
# stored the raw shortfall, which detection then capped at NEGATIVE_UNTAGGED_OFFSET: they are capped on load.
NEGATIVE_MAX_OFFSET = 4.0
NEGATIVE_UNTAGGED_OFFSET = 0.25
# A negative this like one of the class's own shots (cosine of their res4 support kernels) is refused: marking the
# class's own example wrong would suppress the class (an operator's slip, not a look-alike).
NEGATIVE_SAME_AS_SHOT = 0.995
NEGATIVE_SAME_PIXELS = 4.0  # or the same support crop: mean absolute difference in levels (a bank's JPEG moves ~1-2)

# Calibration against frames of the place (ClassRegistry.calibrate(background=...), `airdet classes calibrate`):
# the false alarms per frame a class may raise at SCORE_THRESHOLD; 0.2 raised mean F1 at 0.3 most
# (the calibration-rules experiment, docs/experiments.md); 0.02 holds 20 classes under 0.5 boxes per object-free frame (docs/results.md).
CALIBRATION_BACKGROUND_RATE = 0.2
# Calibration against the frames the operator boxed the shots in, their objects left out (the console's and the ROS
# node's calibrate, README's `airdet classes calibrate --from-coco`): 0.01 held the shipped model's 20 classes at 0.28
# boxes >= 0.3 per object-free photo, 0.02 at 0.52 (docs/results.md); the frames kept for it, newest first.
CALIBRATION_SHOT_FRAMES_RATE = 0.01
CALIBRATION_FRAMES = 60
# The score given to "no box": the engine runs down to it when calibrating (and when measuring a negative's offset).
CALIBRATION_FLOOR = 0.01
# Other classes' first shots scored as wrong examples of a class when it is calibrated from its own shots.
CALIBRATION_OTHERS = 6

# Named settings (ClassRegistry.set_profile, the CLI's --profile, the ROS node's ~profile): config overrides applied
# through the same path as --set (a --set given with a profile is applied after it), of the query-scale keys only,
# which exported graphs take too (airdet.query_scales.RUNTIME_KEYS). "fast" is one pass at the model's own scale;
# "accurate" adds a pass at a 720 px short side (small objects); "near" a pass at a 288 px short side, where an
# object that fills the frame is the size the model was trained on (what the shipped config does since 2026-12-22:
# chosen on real camera frames; docs/results.md: AP and time of each).
ACCURATE_SHORT_SIDE = 720
NEAR_SHORT_SIDE = 288
# the near pass adds only boxes at least this side at the model's scale (0.4x its 480 short side): the objects
# that fill the frame; its smaller boxes are poorer than the model's own pass's and raise false alarms
NEAR_MIN_BOX = 192
PROFILES = {"fast": ("model.input.extra_test_sizes=[]", "model.input.extra_test_max_box=0",
                     "model.input.extra_test_min_box=0"),
            "accurate": (f"model.input.extra_test_sizes=[{ACCURATE_SHORT_SIDE}]", "model.input.extra_test_max_box=0",
                         "model.input.extra_test_min_box=0"),
            "near": (f"model.input.extra_test_sizes=[{NEAR_SHORT_SIDE}]", "model.input.extra_test_max_box=0",
                     f"model.input.extra_test_min_box={NEAR_MIN_BOX}")}

# What runs detection (airdet.runtime.open_engine; the CLI's --engine): eager PyTorch, PyTorch with its query
# backbone compiled by torch.compile, ONNX Runtime (CPU).
ENGINES = ("torch", "torch-compile", "onnxruntime")

# Support crops: zero-padded squares of SUPPORT_SIZE px, with SUPPORT_CONTEXT px of context around the box on its
# long side (model.input.support_size / support_context; an export records the model's own).
SUPPORT_SIZE = 320
SUPPORT_CONTEXT = 16

# ONNX Runtime with per-class proposals runs the class graph this many classes at a time (NMS is per class, so the
# detections are the same; the graph's temporaries stop growing with the class count).
ONNX_CLASS_CHUNK = 8
