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
