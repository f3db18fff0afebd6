"""The class commands the console and the ROS node take from outside (``airdet.commands``): one parser, one set of
limits, each bad request refused before anything is decoded."""
from __future__ import annotations

import json

import pytest

from airdet.commands import bounded_json, check_rate, parse_calibrate_command, parse_class_command


def test_a_good_command_is_parsed():
    cmd = parse_class_command(json.dumps({"name": "helmet", "boxes": [[1, 2, 30, 40]], "replace": True}), "add_class")
    assert (cmd.name, cmd.boxes, cmd.images, cmd.replace) == ("helmet", [[1.0, 2.0, 30.0, 40.0]], None, True)
    assert parse_class_command('{"name": null, "boxes": [[0, 0, 5, 5]]}', "add_negatives").name is None
    assert parse_class_command('{"name": "helmet"}', "remove_class").boxes == []
    assert parse_calibrate_command("") == (0.01, None, False)


@pytest.mark.parametrize("body, error", [
    ({"name": "a", "boxes": [[0, 0, 5, 5]] * 11}, "1 to 10 boxes"),
    ({"name": "a", "boxes": [[0, 0, 5, 5]] * 20000}, "over the limit"),  # one such add_class exhausted memory
    ({"name": "a", "boxes": [[0, 0, 5, 5]], "replace": "false"}, "true or false"),  # "false" read as true
    ({"name": "a", "boxes": [[0, 0, 5, "x"]]}, "four finite numbers"),
    ({"name": "a", "boxes": [[0, 0, 5, 1e400]]}, "four finite numbers"),
    ({"name": 3, "boxes": [[0, 0, 5, 5]]}, "'name' must be a class name"),
    ({"name": "a", "boxes": [[0, 0, 5, 5]], "images": ["a.jpg"]}, "not taken here"),  # no folder allowed
    ({"name": "a", "boxes": [[0, 0, 5, 5]], "shots": 3}, "expected a JSON object"),
])
def test_bad_class_commands_are_refused_with_the_reason(body, error):
    with pytest.raises(ValueError, match=error):
        parse_class_command(json.dumps(body), "add_class")


def test_json_nested_deep_or_large_is_refused_before_parsing():
    with pytest.raises(ValueError, match="nested deeper"):
        bounded_json("[" * 100_000 + "]" * 100_000, "body", max_bytes=10**6)
    with pytest.raises(ValueError, match="over the limit"):
        parse_class_command('{"name": "' + "a" * 70_000 + '"}', "remove_class")


def test_rates_must_be_finite_and_views_booleans():
    for bad in (0, -1, 1e400, float("nan"), True, "0.1", 101):
        with pytest.raises(ValueError, match="rate"):
            check_rate(bad)
    with pytest.raises(ValueError, match="true or false"):
        parse_calibrate_command('{"view": "false"}')
    with pytest.raises(ValueError, match="at most 60"):
        parse_calibrate_command(json.dumps({"images": ["a.jpg"] * 61}))


def test_image_paths_stay_inside_the_allowed_folder(tmp_path):
    root = tmp_path / "shots"
    root.mkdir()
    (root / "a.jpg").write_bytes(b"")
    (root / "escape.jpg").symlink_to(tmp_path / "secret.jpg")
    ok = parse_class_command(json.dumps({"name": "a", "boxes": [[0, 0, 5, 5]], "images": ["a.jpg"]}), "add_shots",
                             root)
    assert ok.images == [(root / "a.jpg").resolve()]
    for bad in ("../secret.jpg", str(tmp_path / "secret.jpg"), "escape.jpg", "/etc/passwd"):
        with pytest.raises(ValueError, match="outside the allowed image folder"):
            parse_class_command(json.dumps({"name": "a", "boxes": [[0, 0, 5, 5]], "images": [bad]}), "add_shots",
                                root)
    with pytest.raises(ValueError, match="one box per image"):
        parse_class_command(json.dumps({"name": "a", "boxes": [[0, 0, 5, 5]] * 2, "images": ["a.jpg"]}),
                            "add_class", root)
