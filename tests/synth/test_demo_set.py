import json

import pytest

from airdet.synth.demo_set import build_demo_set, readable_name
from airdet.pretrained import DEMO_SET


def test_readable_names():
    assert readable_name("emoji:1F4D8") == "blue book"
    assert readable_name("clipart:food/galette_01.png") == "galette"
    assert readable_name("clipart:signs_and_symbols/flags/semaphore/semaphore_yankee.png") == "semaphore yankee"


def test_needs_a_built_benchmark(tmp_path):
    with pytest.raises(FileNotFoundError, match="airdet bench build --preset default"):
        build_demo_set(tmp_path / "nowhere", tmp_path / "demo")


def test_refuses_sources_that_are_not_licence_safe(tmp_path):
    # The tiny benchmark is all procedural shapes, which are not openclipart / Noto emoji.
    from airdet.synth.build import build

    build("tiny", tmp_path / "tiny", progress=False)
    with pytest.raises(ValueError, match="licence-safe"):
        build_demo_set(tmp_path / "tiny", tmp_path / "demo")
    assert not (tmp_path / "demo").exists()


def test_shipped_demo_set_is_consistent():
    sup = json.loads((DEMO_SET / "supports" / "instances.json").read_text())
    qry = json.loads((DEMO_SET / "queries" / "instances.json").read_text())
    assert sup["categories"] == qry["categories"] and len(qry["categories"]) == 5
    for data, folder in ((sup, "supports"), (qry, "queries")):
        assert all((DEMO_SET / folder / im["file_name"]).is_file() for im in data["images"])
    per_class = {c["id"]: sum(a["category_id"] == c["id"] for a in sup["annotations"]) for c in sup["categories"]}
    assert min(per_class.values()) >= 3  # the demo registers 3 shots per class
    text = (DEMO_SET / "SOURCES.md").read_text()
    assert "tuxpaint" not in text.lower() and "wallpaper" not in text.lower()


@pytest.mark.parametrize("ros2", [False, True])
def test_the_demo_bag_holds_the_demo_scenes_on_one_image_topic(tmp_path, ros2):
    from airdet.images import load_image
    from airdet.pretrained import DEMO_SET
    from airdet.sources import image_topics, open_source
    from airdet.synth.demo_bag import write_demo_bag

    scenes = sorted((DEMO_SET / "queries").glob("*.jpg"))[:3]
    out = tmp_path / ("demo" if ros2 else "demo.bag")
    r = write_demo_bag(out, scenes, ros2=ros2, fps=4.0)
    assert r["messages"] == 3 and [t[0] for t in image_topics(out)] == ["/camera/image_raw"]
    frames = list(open_source(str(out), topic="/camera/image_raw"))
    assert [f.timestamp for f in frames] == [100.0, 100.25, 100.5]
    assert all((f.image == load_image(s)).all() for f, s in zip(frames, scenes))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    with pytest.raises(FileExistsError):
        write_demo_bag(out, scenes, ros2=ros2)
