"""Support-guided RPN on the stride-16 fused map, batched over branches (query x class pairs)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.ops import box_iou

from .box_coding import BalancedSampler, BoxCoder, Matcher, clip_boxes
from .losses import box_regression_loss, rpn_objectness_loss
from .nms import DROPPED, nms_within_rows
from .shared_proposals import Proposals
from .relations import init_linear


def anchor_grid(base_anchors: Tensor, stride: int, height: int, width: int, offset: float = 0.0) -> Tensor:
    """All anchors of a feature map, location-major: [H * W * A, 4] XYXY in input pixels.

    Cell (i, j) is centred at (stride * j + offset, stride * i + offset).
    """
    ys = torch.arange(height, device=base_anchors.device, dtype=base_anchors.dtype) * stride + offset
    xs = torch.arange(width, device=base_anchors.device, dtype=base_anchors.dtype) * stride + offset
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    shifts = torch.stack([xx, yy, xx, yy], dim=-1).reshape(-1, 1, 4)  # [H*W, 1, 4]
    return (shifts + base_anchors[None]).reshape(-1, 4)


def cell_anchors(sizes: tuple[int, ...], aspect_ratios: tuple[float, ...], rounded: bool = True) -> Tensor:
    """The A = len(aspect_ratios) * len(sizes) anchors of one cell, centred on 0: [A, 4] XYXY, ratio-major
    (anchor a = ratio_index * len(sizes) + size_index; height / width = the ratio, area = size ** 2)."""
    if rounded:
        return AnchorGenerator().generate_anchors(list(sizes), list(aspect_ratios))
    s = torch.as_tensor(sizes, dtype=torch.float32)
    h_ratio = torch.as_tensor(aspect_ratios, dtype=torch.float32).sqrt()
    ws = (s[None, :] / h_ratio[:, None]).reshape(-1)
    hs = (s[None, :] * h_ratio[:, None]).reshape(-1)
    return torch.stack([-ws, -hs, ws, hs], dim=1) / 2


class SupportGuidedRPN(nn.Module):
    """RPN over support-attended features (A-RPN), one set of proposals per branch.

    Args:
        in_channels: channels of the fused stride-16 map.
        anchor_sizes, aspect_ratios: anchors on the single stride-16 level.
        stride: the map's stride in input pixels.
        fg_iou, bg_iou: anchor matching thresholds (low-quality matches allowed).
        batch_size_per_image, positive_fraction: anchors sampled per branch for the losses.
        pre_nms_top_n, post_nms_top_n: {"train": n, "test": n} per branch.
        nms_thresh: NMS IoU within a branch.
        anchor_offset: pixels from a cell's corner (stride * index) to its anchors' centre; 0 as in torchvision,
            but a backbone whose receptive fields are centred elsewhere (TF "SAME" padding) fits better with its
            own centre.
        round_anchors: round the cell anchors to whole pixels (torchvision's generator) or keep them exact
            (detectron2's, the release's).
    """

    def __init__(
        self,
        in_channels: int,
        anchor_sizes: tuple[int, ...],
        aspect_ratios: tuple[float, ...],
        stride: int,
        fg_iou: float,
        bg_iou: float,
        batch_size_per_image: int,
        positive_fraction: float,
        pre_nms_top_n: dict[str, int],
        post_nms_top_n: dict[str, int],
        nms_thresh: float,
        anchor_offset: float = 0.0,
        min_box_size: float = 1e-3,
        round_anchors: bool = True,
    ) -> None:
        super().__init__()
        base = cell_anchors(anchor_sizes, aspect_ratios, round_anchors)
        self.register_buffer("base_anchors", base, persistent=False)
        num_anchors = base.shape[0]
        self.stride = stride
        self.anchor_offset = anchor_offset
        self.conv = nn.Conv2d(in_channels, in_channels, 3, padding=1)
        self.objectness = nn.Conv2d(in_channels, num_anchors, 1)
        self.deltas = nn.Conv2d(in_channels, num_anchors * 4, 1)
        for layer in (self.conv, self.objectness, self.deltas):
            init_linear(layer, std=0.01)
        self.box_coder = BoxCoder(weights=(1.0, 1.0, 1.0, 1.0))
        self.matcher = Matcher(fg_iou, bg_iou, allow_low_quality_matches=True)
        self.sampler = BalancedSampler(batch_size_per_image, positive_fraction)
        self.pre_nms_top_n = pre_nms_top_n
        self.post_nms_top_n = post_nms_top_n
        self.nms_thresh = nms_thresh
        self.min_box_size = min_box_size

    def predict(self, features: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The RPN's convs on fused maps [N, C, H, W] -> objectness [N, H*W*A], deltas [N, H*W*A, 4] and the map's
        anchors [H*W*A, 4] (location-major, as ``anchor_grid``)."""
        n, _, h, w = features.shape
        t = F.relu(self.conv(features))
        objectness = self.objectness(t).permute(0, 2, 3, 1).reshape(n, -1)
        deltas = self.deltas(t).reshape(n, -1, 4, h, w).permute(0, 3, 4, 1, 2).reshape(n, -1, 4)
        return objectness, deltas, anchor_grid(self.base_anchors, self.stride, h, w, self.anchor_offset)

    def propose(self, features: Tensor, image_sizes: Tensor) -> Proposals:
        """Inference: fused maps [N, C, H, W] and image sizes [N, 2] (or [1, 2] for branches of one image) ->
        ``Proposals`` (boxes XYXY in resized pixels, branch, objectness, rank within the branch), branch-major and
        by objectness within one."""
        objectness, deltas, anchors = self.predict(features)
        return self.select_proposals(anchors, objectness, deltas, image_sizes, "train" if self.training else "test")

    def forward(
        self,
        features: Tensor,
        image_sizes: Tensor,
        gt_boxes: list[Tensor] | None = None,
    ) -> tuple[list[Tensor], dict[str, Tensor]]:
        """Propose boxes for every branch (training, or inference with losses).

        Args:
            features: fused maps, [N, C, H, W], one per branch.
            image_sizes: [N, 2] (height, width) of each branch's resized query, before padding.
            gt_boxes: per branch, [n_i, 4] XYXY in resized pixels; an empty tensor marks a negative branch whose
                anchors are all background. None at inference.

        Returns:
            (proposals, losses): per branch [P_i, 4] XYXY boxes sorted by objectness (detached), and
            ``loss_rpn_cls`` / ``loss_rpn_box`` when gt_boxes is given (else empty).
        """
        n = features.shape[0]
        objectness, deltas, anchors = self.predict(features)
        mode = "train" if self.training else "test"
        # Faster R-CNN does not backprop through the proposals' coordinates.
        selected = self.select_proposals(anchors, objectness.detach(), deltas.detach(), image_sizes, mode)
        proposals = list(selected.boxes.split(torch.bincount(selected.branch, minlength=n).tolist()))
        losses: dict[str, Tensor] = {}
        if gt_boxes is not None:
            labels, targets = self.anchor_targets(anchors, gt_boxes)
            pos, neg = self.sampler(list(labels))
            sampled_pos = torch.stack(pos).bool()
            sampled = sampled_pos | torch.stack(neg).bool()
            losses["loss_rpn_cls"] = rpn_objectness_loss(objectness[sampled], labels[sampled].clamp(min=0))
            losses["loss_rpn_box"] = box_regression_loss(
                deltas[sampled_pos], targets[sampled_pos], normalizer=int(sampled.sum().clamp(min=1))
            )
        return proposals, losses

    def anchor_targets(self, anchors: Tensor, gt_boxes: list[Tensor]) -> tuple[Tensor, Tensor]:
        """Labels [N, M] (1 fg, 0 bg, -1 ignore) and encoded regression targets [N, M, 4] for every anchor."""
        labels, targets = [], []
        for gt in gt_boxes:
            if gt.numel() == 0:
                # Negative branch (or no box of the class): every anchor is background.
                labels.append(torch.zeros(len(anchors), device=anchors.device))
                targets.append(torch.zeros_like(anchors))
                continue
            matched = self.matcher(box_iou(gt, anchors))  # [M], -1 below bg_iou, -2 between thresholds
            lab = (matched >= 0).float()
            lab[matched == Matcher.BETWEEN_THRESHOLDS] = -1.0
            targets.append(self.box_coder.encode_single(gt[matched.clamp(min=0)], anchors))
            labels.append(lab)
        return torch.stack(labels), torch.stack(targets)

    def select_proposals(
        self, anchors: Tensor, objectness: Tensor, deltas: Tensor, image_sizes: Tensor, mode: str
    ) -> Proposals:
        """Top-k, decode, clip, drop tiny boxes, NMS and top-k again, for all branches at once.

        Tensor operations only (no loop over branches, no ``.tolist()``), so the ONNX class graph traces this same
        method: objectness [N, M], deltas [N, M, 4], image_sizes [N, 2] or [1, 2] -> ``Proposals`` [P].
        """
        n, m = objectness.shape
        # a constant when traced: the test-time short side (>= 100 px) gives far more anchors than pre_nms_top_n,
        # which the ONNX engine checks before it runs the graph
        k = min(self.pre_nms_top_n[mode], m)
        scores, idx = objectness.topk(k, dim=1)  # [N, k], descending
        boxes = self.box_coder.decode_single(deltas.gather(1, idx[..., None].expand(-1, -1, 4)).reshape(-1, 4),
                                             anchors[idx.reshape(-1)]).reshape(n, k, 4)
        boxes = clip_boxes(boxes, image_sizes[:, None])
        # remove_small_boxes' rule; a dropped box suppresses nothing, as when it is removed before the NMS
        wh = boxes[..., 2:] - boxes[..., :2]
        small = (wh[..., 0] < self.min_box_size) | (wh[..., 1] < self.min_box_size)
        scores = torch.where(small, torch.full_like(scores, DROPPED), scores)
        kept = nms_within_rows(boxes, scores, self.nms_thresh)  # [N, k]
        # the per-branch cap without a sort: a running count of survivors along each score-sorted row
        rank = torch.cumsum(kept, dim=1) - 1
        chosen = ((kept > 0) & (rank < self.post_nms_top_n[mode])).reshape(-1).nonzero().squeeze(1)
        return Proposals(boxes.reshape(-1, 4)[chosen], chosen // k, scores.reshape(-1)[chosen],
                         rank.reshape(-1)[chosen].long())


__all__ = ["SupportGuidedRPN", "anchor_grid"]
