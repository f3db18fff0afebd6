import json

import pytest
import torch

from airdet.checkpoint import CheckpointError, config_path, load_checkpoint, model_fingerprint, save_checkpoint
from airdet.config import config_to_dict
from tests.conftest import build_tiny, tiny_config


def test_round_trip_gives_identical_model(tmp_path):
    model, cfg = build_tiny(), tiny_config()
    path = save_checkpoint(tmp_path / "m.safetensors", model, cfg)
    assert config_path(path).is_file()
    side = json.loads(config_path(path).read_text())
    assert side["config"]["model"]["head"]["box_hidden"] == 32
    loaded, cfg2 = load_checkpoint(path)
    assert cfg2.model.head == cfg.model.head and cfg2.model.rpn == cfg.model.rpn
    assert model_fingerprint(loaded) == model_fingerprint(model)
    for (k, a), (_, b) in zip(sorted(model.state_dict().items()), sorted(loaded.state_dict().items())):
        assert torch.equal(a, b), k
    # No temporary files left behind by the atomic writes.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "m.safetensors"]


def test_half_precision_checkpoint_loads_as_float(tmp_path):
    model, cfg = build_tiny(), tiny_config()
    path = save_checkpoint(tmp_path / "h.safetensors", model, cfg, half=True)
    loaded, _ = load_checkpoint(path)
    w = loaded.rpn.conv.weight
    assert w.dtype == torch.float32
    torch.testing.assert_close(w, model.rpn.conv.weight.half().float())


def test_corrupt_and_foreign_checkpoints_are_refused(tmp_path):
    model, cfg = build_tiny(), tiny_config()
    path = save_checkpoint(tmp_path / "m.safetensors", model, cfg)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.safetensors")
    # Weights of the A-RPN architecture under an AirDet config: a clear architecture error.
    other = save_checkpoint(tmp_path / "arpn.safetensors", build_tiny("arpn_lite0"), tiny_config("arpn_lite0"))
    config_path(other).write_text(json.dumps({"config": config_to_dict(cfg)}))
    with pytest.raises(CheckpointError, match="another architecture.*missing"):
        load_checkpoint(other)


class _Touch:
    """Unpickling this creates a file: proof that a pickle was executed."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.path),))


def test_pickle_files_are_never_loaded(tmp_path):
    import pickle

    witness = tmp_path / "unpickled"
    for name, write in (("evil.safetensors", lambda p: p.write_bytes(pickle.dumps(_Touch(witness)))),
                        ("torch.safetensors", lambda p: torch.save({"x": _Touch(witness)}, p))):
        path = tmp_path / name  # a pickle with a safetensors name
        write(path)
        with pytest.raises(CheckpointError, match="not a readable safetensors"):
            load_checkpoint(path)
        assert not witness.exists(), f"{name} was unpickled"
    pickle.loads(pickle.dumps(_Touch(witness)))  # the witness works: unpickling does create it
    assert witness.exists()


def test_fingerprint_does_not_depend_on_the_thread_count(tmp_path):
    """A bank saved under `airdet --threads 2` must load under `--threads 1` (a float32 sum's last digits moved with
    the threads and, with them, the fingerprint of the shipped model)."""
    from airdet import Detector

    det = Detector.from_pretrained()
    before = torch.get_num_threads()
    try:
        prints = set()
        for threads in (1, 2, 3):
            torch.set_num_threads(threads)
            prints.add(model_fingerprint(det.model))
    finally:
        torch.set_num_threads(before)
    assert len(prints) == 1


def test_bank_with_the_legacy_fingerprint_still_loads(tmp_path):
    from airdet import Detector
    from airdet.classes import read_header, save_bank

    det = Detector.from_pretrained()
    gen = torch.Generator().manual_seed(0)
    crops = (torch.rand(2, 64, 64, 3, generator=gen) * 255).to(torch.uint8).numpy()
    det.add_class("thing", list(crops), [[8, 8, 56, 56]] * 2)
    # a bank written by a release whose fingerprint summed in float32
    save_bank(tmp_path / "old.safetensors", det.class_entries(), None, model_fingerprint(det.model, legacy=True),
              det.model_name)
    other = Detector.from_pretrained()
    other.load_classes(tmp_path / "old.safetensors")
    assert other.classes == ["thing"]
    assert read_header(tmp_path / "old.safetensors")["model_fingerprint"] != other.fingerprint
