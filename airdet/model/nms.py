"""Non-maximum suppression inside each row of a [N, k] box table, one code path for eager PyTorch and ONNX.

A row is one branch (a query image paired with one class). Eager PyTorch runs torchvision's ``batched_nms`` over
all rows at once; the ONNX export writes one NonMaxSuppression with the rows as its batch axis. The exporter's
generic route for ``batched_nms`` (one NMS over all N * k boxes, offset apart) costs ONNX Runtime time quadratic in
N * k; per row it is N times k.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torchvision.ops import batched_nms

# A score below every real one marks a box that takes no part (ONNX's NonMaxSuppression drops boxes under its
# score_threshold input, FLOOR): the same as removing it before the NMS.
DROPPED, FLOOR = -3.0e38, -1.0e38


class _RowNMS(torch.autograd.Function):
    """boxes [N, k, 4], scores [N, k] -> [M, 3] int64 rows (row, 0, index in row) of the survivors."""

    @staticmethod
    def forward(ctx, boxes: Tensor, scores: Tensor, iou_threshold: float) -> Tensor:
        n, k = scores.shape
        flat = scores.reshape(-1)
        valid = (flat > FLOOR).nonzero().squeeze(1)
        row = torch.arange(n, device=scores.device).repeat_interleave(k)
        keep = valid[batched_nms(boxes.reshape(-1, 4)[valid], flat[valid], row[valid], iou_threshold)]
        return torch.stack([keep // k, torch.zeros_like(keep), keep % k], dim=1)

    @staticmethod
    def symbolic(g, boxes, scores, iou_threshold: float):
        axis = g.op("Constant", value_t=torch.tensor([1], dtype=torch.long))
        return g.op("NonMaxSuppression", boxes, g.op("Unsqueeze", scores, axis),
                    g.op("Constant", value_t=torch.tensor([2 ** 62], dtype=torch.long)),
                    g.op("Constant", value_t=torch.tensor([iou_threshold], dtype=torch.float)),
                    g.op("Constant", value_t=torch.tensor([FLOOR], dtype=torch.float)))


def nms_within_rows(boxes: Tensor, scores: Tensor, iou_threshold: float) -> Tensor:
    """The survivors of NMS inside each row, as a float mask [N, k] (1.0 kept): boxes [N, k, 4] XYXY, scores
    [N, k]; a box scored ``DROPPED`` is neither kept nor suppresses anything."""
    n, k = scores.shape
    rows = _RowNMS.apply(boxes, scores, float(iou_threshold))
    keep = rows[:, 0] * k + rows[:, 2]
    return torch.zeros(n * k, dtype=boxes.dtype, device=boxes.device).index_fill(0, keep, 1.0).reshape(n, k)


def first_per_group(group: Tensor, num_groups: int, cap: int) -> Tensor:
    """For rows in score order, which are among the first ``cap`` of their group: group [M] int64 in
    [0, num_groups) -> [M] bool. A running count per group (no sort, no bincount), so it traces to ONNX."""
    onehot = (group[:, None] == torch.arange(num_groups, device=group.device)[None]).to(torch.float32)
    rank = (torch.cumsum(onehot, dim=0) * onehot).sum(dim=1) - 1
    return rank < cap
