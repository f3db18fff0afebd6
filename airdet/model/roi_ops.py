"""ROIAlign with a fast CPU backward: the same forward as torchvision's, and the gradient as one sparse matrix
product instead of torchvision's per-sample scatter loop (about 10x its own forward on a CPU).

ROIAlign is linear in the feature map: ``out[r, :, p] = sum_j S[r * P + p, j] * x_flat[j, :]`` with a sparse ``S``
that holds, for every bin p of ROI r, the bilinear weights of its sampling points (divided by their count) on the
flattened (image, y, x) grid. The input gradient is then ``S^T @ grad_out``: a few hundred thousand non-zeros times
the channels, where torchvision's kernel walks every (ROI, channel, bin, sample) with scattered writes.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torchvision.ops import roi_align


def roi_align_weights(rois: Tensor, feature_shape: tuple[int, int, int], output_size: tuple[int, int],
                      spatial_scale: float) -> Tensor:
    """The sparse ``S^T`` of ROIAlign (aligned=True, adaptive sampling_ratio=0), exactly as torchvision samples.

    Args:
        rois: [R, 5] (image index, x1, y1, x2, y2) in input pixels.
        feature_shape: (B, H, W) of the feature map.
        output_size: (ph, pw).
        spatial_scale: feature pixels per input pixel.

    Returns:
        A coalesced sparse COO tensor [B * H * W, R * ph * pw].
    """
    b, h, w = feature_shape
    ph, pw = output_size
    r = rois.shape[0]
    dev = rois.device
    ft = rois.dtype  # float32 arithmetic in torchvision's order, so the sample grid and positions are its own
    rois = rois.detach()
    start = rois[:, 1:3] * spatial_scale - 0.5  # (x, y); aligned=True: pixel centres at +0.5
    size = rois[:, 3:5] * spatial_scale - 0.5 - start  # may be <= 0 with aligned=True: no samples then
    bins = torch.tensor([pw, ph], device=dev, dtype=ft)
    bin_size = size / bins
    grid = torch.ceil(size / bins).clamp(min=0).long()  # samples per bin along (x, y)
    count = (grid[:, 0] * grid[:, 1]).clamp(min=1).to(ft)
    gx, gy = int(grid[:, 0].max().clamp(min=1)), int(grid[:, 1].max().clamp(min=1))
    # sample coordinates: [R, ph, gy] for y and [R, pw, gx] for x; samples beyond a ROI's own grid are masked
    iy = torch.arange(gy, device=dev, dtype=ft)
    ix = torch.arange(gx, device=dev, dtype=ft)
    py = torch.arange(ph, device=dev, dtype=ft)
    px = torch.arange(pw, device=dev, dtype=ft)
    gyr, gxr = grid[:, 1].to(ft), grid[:, 0].to(ft)
    y = (start[:, 1, None, None] + py[None, :, None] * bin_size[:, 1, None, None]
         + (iy[None, None, :] + 0.5) * bin_size[:, 1, None, None] / gyr.clamp(min=1)[:, None, None])
    x = (start[:, 0, None, None] + px[None, :, None] * bin_size[:, 0, None, None]
         + (ix[None, None, :] + 0.5) * bin_size[:, 0, None, None] / gxr.clamp(min=1)[:, None, None])
    my = iy[None, None, :] < gyr[:, None, None]
    mx = ix[None, None, :] < gxr[:, None, None]

    def axis(c: Tensor, size_: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        inside = (c >= -1.0) & (c <= size_)
        c = c.clamp(min=0)
        low = c.floor().long()
        at_edge = low >= size_ - 1
        low = torch.where(at_edge, torch.full_like(low, size_ - 1), low)
        high = torch.where(at_edge, low, low + 1)
        c = torch.where(at_edge, low.to(c.dtype), c)
        frac = c - low
        return low, high, 1 - frac, frac, inside

    y_lo, y_hi, wy_lo, wy_hi, in_y = axis(y, h)
    x_lo, x_hi, wx_lo, wx_hi, in_x = axis(x, w)
    # broadcast to [R, ph, gy, pw, gx]
    def e(t: Tensor, is_y: bool) -> Tensor:
        return t[:, :, :, None, None] if is_y else t[:, None, None, :, :]

    valid = e(my & in_y, True) & e(mx & in_x, False)
    img = rois[:, 0].long()[:, None, None, None, None]
    row = (torch.arange(r, device=dev)[:, None, None, None, None] * (ph * pw)
           + torch.arange(ph, device=dev)[None, :, None, None, None] * pw
           + torch.arange(pw, device=dev)[None, None, None, :, None])
    norm = count[:, None, None, None, None]
    idx, val, rows = [], [], []
    for yy, wy in ((y_lo, wy_lo), (y_hi, wy_hi)):
        for xx, wx in ((x_lo, wx_lo), (x_hi, wx_hi)):
            col = (img * h + e(yy, True)) * w + e(xx, False)
            wt = e(wy, True) * e(wx, False) / norm
            col, wt, rw = torch.broadcast_tensors(col, wt, row)
            v = valid.expand_as(col)
            idx.append(col[v])
            val.append(wt[v])
            rows.append(rw[v])
    indices = torch.stack([torch.cat(idx), torch.cat(rows)])
    return torch.sparse_coo_tensor(indices, torch.cat(val), (b * h * w, r * ph * pw),
                                   check_invariants=False).coalesce()


class _ROIAlignSparseBackward(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, rois: Tensor, output_size: tuple[int, int], spatial_scale: float) -> Tensor:
        ctx.save_for_backward(rois)
        ctx.meta = (tuple(x.shape), output_size, spatial_scale, x.dtype)
        return roi_align(x, rois, output_size, spatial_scale, sampling_ratio=0, aligned=True)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, None, None, None]:
        (rois,) = ctx.saved_tensors
        (b, c, h, w), output_size, scale, dtype = ctx.meta
        if rois.shape[0] == 0:  # no ROI (e.g. none small enough for a pyramid level): no gradient to spread
            return grad.new_zeros(b, c, h, w), None, None, None
        st = roi_align_weights(rois, (b, h, w), output_size, scale).to(dtype)
        g = grad.permute(0, 2, 3, 1).reshape(-1, c)  # [R * ph * pw, C]
        gx = torch.sparse.mm(st, g.contiguous())  # [B * H * W, C]
        return gx.view(b, h, w, c).permute(0, 3, 1, 2), None, None, None


def roi_align_c4(x: Tensor, rois: Tensor, output_size: tuple[int, int], spatial_scale: float) -> Tensor:
    """``torchvision.ops.roi_align(x, rois, output_size, spatial_scale, sampling_ratio=0, aligned=True)``, the
    model's one ROIAlign setting, with the sparse backward on CPU (torchvision's own elsewhere).

    x: [B, C, H, W]; rois: [R, 5] -> [R, C, ph, pw].
    """
    if x.requires_grad and x.device.type == "cpu" and torch.is_grad_enabled():
        return _ROIAlignSparseBackward.apply(x, rois, tuple(output_size), float(spatial_scale))
    return roi_align(x, rois, output_size, spatial_scale, sampling_ratio=0, aligned=True)
