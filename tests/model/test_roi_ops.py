import pytest
import torch
from torchvision.ops import roi_align

from airdet.model.roi_ops import roi_align_c4


@pytest.mark.parametrize("shape,size,scale", [((1, 24, 15, 20), 7, 1 / 32), ((3, 16, 8, 8), 7, 1 / 32),
                                              ((2, 8, 30, 40), 14, 1 / 16)])
def test_sparse_roi_align_backward_equals_torchvision(shape, size, scale):
    g = torch.Generator().manual_seed(0)
    b, c, h, w = shape
    x = torch.randn(shape, generator=g, requires_grad=True)
    r = 40
    xy = torch.rand(r, 2, generator=g) * torch.tensor([w, h]) / scale * 1.2 - 30  # some ROIs leave the map
    wh = torch.rand(r, 2, generator=g) * torch.tensor([w, h]) / scale * 0.8
    rois = torch.cat([torch.randint(0, b, (r, 1), generator=g).float(), xy, xy + wh], 1)
    rois[0, 3:] = rois[0, 1:3]  # empty
    rois[1, 1:] = torch.tensor([-500.0, -500.0, -400.0, -400.0])  # wholly outside
    grad = torch.randn(r, c, size, size, generator=g)
    ref = roi_align(x, rois, (size, size), scale, sampling_ratio=0, aligned=True)
    ref.backward(grad)
    ref_grad, x.grad = x.grad.clone(), None
    out = roi_align_c4(x, rois, (size, size), scale)
    out.backward(grad)
    assert torch.equal(out, ref)
    torch.testing.assert_close(x.grad, ref_grad, rtol=0, atol=1e-5)


def test_part_and_cross_class_suppression():
    from airdet.model.roi_heads import suppress_parts_and_overlaps

    # by decreasing score: a board (class 0), half of it (class 0), the same board claimed by class 1, the same
    # half claimed by class 1 (kept by the part rule: another class), a box of image 1 on the same spot
    boxes = torch.tensor([[0.0, 0, 100, 100], [0, 0, 50, 100], [2, 2, 100, 100], [0, 0, 50, 100], [0, 0, 100, 100]])
    branch = torch.tensor([0, 0, 1, 1, 2])
    image = torch.tensor([0, 0, 0, 0, 1])
    assert suppress_parts_and_overlaps(boxes, branch, image, 0.0, 0.0).tolist() == [0, 1, 2, 3, 4]
    assert suppress_parts_and_overlaps(boxes, branch, image, 0.8, 0.0).tolist() == [0, 2, 4]
    assert suppress_parts_and_overlaps(boxes, branch, image, 0.0, 0.7).tolist() == [0, 1, 4]
    # one pass: the half of class 1 goes by the half of class 0, itself suppressed by the part rule
    assert suppress_parts_and_overlaps(boxes, branch, image, 0.8, 0.7).tolist() == [0, 4]
    # a box never suppresses itself or a higher-scoring one; no boxes, no survivors
    assert suppress_parts_and_overlaps(boxes[:1], branch[:1], image[:1], 0.5, 0.5).tolist() == [0]
    assert suppress_parts_and_overlaps(boxes[:0], branch[:0], image[:0], 0.5, 0.5).tolist() == []


def test_sparse_backward_with_no_roi_gives_a_zero_gradient():
    x = torch.randn(1, 3, 8, 8, requires_grad=True)
    out = roi_align_c4(x, torch.zeros(0, 5), (2, 2), 1.0)
    assert out.shape == (0, 3, 2, 2)
    (out.sum() + x.sum() * 0).backward()
    assert torch.equal(x.grad, torch.zeros_like(x))
