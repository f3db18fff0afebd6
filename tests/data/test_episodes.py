import pytest
import torch
from torch.utils.data import DataLoader

from airdet.data.base_set import prepare_base_set
from airdet.data.dataset import load_coco
from airdet.data.episodes import EpisodeDataset, EpisodeSampler, collate_episodes, episode_inputs
from airdet.data.support import SupportPool
from tests.conftest import build_tiny
from tests.fixtures import make_coco


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("episodes")
    ds = load_coco(make_coco(root, 16, seed=3), root / "images")
    records, _ = prepare_base_set(ds, base_ids=[1, 2, 3], min_area=0)
    pool = SupportPool(ds, [1, 2, 3])
    return EpisodeDataset(ds, records, pool, shots=2, ways=2, support_size=64, seed=7)


def test_episode_contents(episodes):
    ep = episodes[(0, 0)]
    rec = episodes.records[0]
    assert ep["support_crops"].shape == (2, 2, 3, 64, 64) and ep["support_crops"].dtype == torch.uint8
    pos, neg = ep["category_ids"]
    assert pos == rec.category_id and neg != pos
    present = {a.category_id for a in episodes.dataset.annotations_of_image(rec.image_id)}
    assert neg not in present  # the negative class is absent from the query
    assert ep["boxes"].shape == (len(rec.boxes_xyxy), 4)


def test_deterministic_and_resampled_each_draw(episodes):
    a, b = episodes[(0, 5)], episodes[(0, 5)]
    assert torch.equal(a["support_crops"], b["support_crops"]) and a["category_ids"] == b["category_ids"]
    others = [episodes[(0, d)] for d in range(6, 12)]
    assert any(not torch.equal(o["support_crops"][0], a["support_crops"][0]) for o in others)


def test_sampler_shards_partition_the_stream_and_resume():
    full = list(EpisodeSampler(10, seed=1, num_draws=40))
    r0 = list(EpisodeSampler(10, seed=1, rank=0, world_size=2, num_draws=40))
    r1 = list(EpisodeSampler(10, seed=1, rank=1, world_size=2, num_draws=40))
    assert sorted(r0 + r1, key=lambda x: x[1]) == full
    assert {d for _, d in r0} == set(range(0, 40, 2))
    # Each pass visits every record once, in a new order.
    assert sorted(r for r, _ in full[:10]) == list(range(10)) and full[:10] != full[10:20]
    # Resuming at draw 17 continues the same stream.
    assert list(EpisodeSampler(10, seed=1, start=17, num_draws=40)) == full[17:]
    assert list(EpisodeSampler(10, seed=1, rank=1, world_size=2, start=17, num_draws=40)) == [x for x in r1 if x[1] >= 17]
    assert len(EpisodeSampler(10, seed=1, rank=1, world_size=2, start=17, num_draws=40)) == 12


def test_workers_give_the_same_episodes(episodes):
    def draws(workers):
        loader = DataLoader(episodes, batch_size=2, sampler=EpisodeSampler(len(episodes), seed=2, num_draws=6),
                            num_workers=workers, collate_fn=collate_episodes)
        return [b for b in loader]

    a, b = draws(0), draws(2)
    assert [x["draws"] for x in a] == [x["draws"] for x in b]
    for x, y in zip(a, b):
        assert torch.equal(x["support_crops"], y["support_crops"])


def test_episode_batch_trains_the_model(episodes):
    batch = collate_episodes([episodes[(i, i)] for i in range(2)])
    inp = episode_inputs(batch)
    assert inp["crops"].shape == (4, 2, 3, 64, 64) and inp["query_index"].tolist() == [0, 0, 1, 1]
    assert [len(g) for g in inp["gt_boxes"]][1::2] == [0, 0]
    model = build_tiny().train()
    protos = model.encode_supports(inp["crops"], inp["crop_boxes"])
    _, losses = model(inp["images"], protos, inp["query_index"], inp["labels"], inp["gt_boxes"])
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
