"""The ROI pyramid: each ROI pooled from the level its size fits, in the caller's order."""
import torch

from airdet.model.roi_ops import roi_align_c4
from airdet.model.roi_pyramid import ROIPyramid, merge_by_index
from tests.conftest import build_tiny


def test_merge_by_index_restores_the_order():
    rows = torch.arange(6.0)[:, None]
    idx = [torch.tensor([4, 0, 2]), torch.tensor([5, 1, 3])]
    parts = [rows[i] * 10 for i in idx]
    assert merge_by_index(parts, idx)[:, 0].tolist() == [0, 10, 20, 30, 40, 50]


def test_zero_lateral_gives_upsampled_res5_and_rejects_a_size_of_zero():
    pyr = ROIPyramid(4, 6, 64)
    res4, res5 = torch.randn(1, 4, 8, 10), torch.randn(1, 6, 4, 5)
    up = torch.nn.functional.interpolate(res5, size=(8, 10), mode="bilinear", align_corners=False)
    torch.testing.assert_close(pyr.fine_map(res4, res5), up)
    assert pyr.is_fine(torch.tensor([[0, 0, 0, 63, 63], [0, 0, 0, 64, 64], [0, 10, 10, 10, 500]])).tolist() == [
        True, False, True]
    import pytest

    with pytest.raises(ValueError, match="fine_below"):
        ROIPyramid(4, 6, 0)


def test_small_rois_pool_from_p4_and_large_ones_as_without_the_pyramid():
    torch.manual_seed(0)
    model = build_tiny(extra=["model.head.fine_pooling_below=64"]).eval()
    plain = build_tiny().eval()
    plain.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith("pyramid.")})
    with torch.no_grad():
        model.pyramid.lateral.weight.normal_(std=0.1)
        res4 = torch.randn(1, model.backbone.channels["res4"], 16, 20)
        sources = model.query_sources(res4)
        assert len(sources) == 6
        rois = torch.tensor([[0, 10.0, 10, 200, 180], [0, 20, 30, 50, 60], [0, 100, 40, 300, 250],
                             [0, 5, 5, 40, 30]])
        feats, (local_q, patch_q) = model.pool_query(sources, rois)
        ref, (ref_local, _) = plain.pool_query(plain.query_sources(res4), rois)
        for i in (0, 2):  # large: res5, as the model without the pyramid
            torch.testing.assert_close(feats[i], ref[i])
            torch.testing.assert_close(local_q[i], ref_local[i])
        for i in (1, 3):  # small: P4 at stride 16
            torch.testing.assert_close(feats[i], roi_align_c4(sources[3], rois[i:i + 1], (7, 7), 1 / 16)[0])
            torch.testing.assert_close(patch_q[i], roi_align_c4(sources[5], rois[i:i + 1], (7, 7), 1 / 16)[0])
