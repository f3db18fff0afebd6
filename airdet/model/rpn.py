"""Support-guided RPN on the fused maps, batched over branches (query x class pairs): the paper's one stride-16
level, optionally with a second, stride-8 level for small objects (its own conv and anchors)."""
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
        fine_channels, fine_anchor_sizes, fine_pre_nms_top_n: a second level on a stride-8 map of
            ``fine_channels`` channels, with its own 3x3 conv and predictors (the main level's are not shared:
            its channels differ) and anchors ``fine_anchor_sizes`` x ``aspect_ratios``; each level gives its
            own top ``pre_nms_top_n`` anchors to one NMS. Empty sizes: the single level of the paper.
        fine_quota: {"train": n, "test": n}: of a branch's ``post_nms_top_n`` proposals, up to n are the stride-8
            level's best NMS survivors whatever their rank over both levels (0: one ranking over both). Small
            objects are found but out-ranked: without it the stride-8 level gives a fifth of the proposals.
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
        fine_channels: int = 0,
        fine_anchor_sizes: tuple[int, ...] = (),
        fine_pre_nms_top_n: dict[str, int] | None = None,
        fine_quota: dict[str, int] | None = None,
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
        self.fine = bool(fine_anchor_sizes)
        if self.fine:
            if fine_channels <= 0 or not fine_pre_nms_top_n:
                raise ValueError("a stride-8 RPN level needs fine_channels > 0 and fine_pre_nms_top_n")
            fine_base = cell_anchors(fine_anchor_sizes, aspect_ratios, round_anchors)
            self.register_buffer("fine_base_anchors", fine_base, persistent=False)
            self.fine_stride = stride // 2
            self.fine_conv = nn.Conv2d(fine_channels, fine_channels, 3, padding=1)
            self.fine_objectness = nn.Conv2d(fine_channels, fine_base.shape[0], 1)
            self.fine_deltas = nn.Conv2d(fine_channels, fine_base.shape[0] * 4, 1)
            for layer in (self.fine_conv, self.fine_objectness, self.fine_deltas):
                init_linear(layer, std=0.01)
            # a prior of 1 % objectness (as RetinaNet's), so that a new level added to a trained RPN does not
            # start by out-ranking the trained level's confident background with logits near 0
            nn.init.constant_(self.fine_objectness.bias, -4.6)
        self.fine_pre_nms_top_n = fine_pre_nms_top_n or {}
        self.fine_quota = {"train": 0, "test": 0, **(fine_quota or {})}
        if any(q < 0 for q in self.fine_quota.values()):
            raise ValueError(f"fine_quota must be >= 0, got {self.fine_quota}")
        self.box_coder = BoxCoder(weights=(1.0, 1.0, 1.0, 1.0))
        self.matcher = Matcher(fg_iou, bg_iou, allow_low_quality_matches=True)
        self.sampler = BalancedSampler(batch_size_per_image, positive_fraction)
        self.pre_nms_top_n = pre_nms_top_n
        self.post_nms_top_n = post_nms_top_n
        self.nms_thresh = nms_thresh
        self.min_box_size = min_box_size

    @staticmethod
    def _level(conv: nn.Module, objectness: nn.Module, deltas: nn.Module, features: Tensor
               ) -> tuple[Tensor, Tensor]:
        n, _, h, w = features.shape
        t = F.relu(conv(features))
        return (objectness(t).permute(0, 2, 3, 1).reshape(n, -1),
                deltas(t).reshape(n, -1, 4, h, w).permute(0, 3, 4, 1, 2).reshape(n, -1, 4))

    def predict(self, features: Tensor | list[Tensor]) -> tuple[list[Tensor], list[Tensor], list[Tensor]]:
        """The RPN's convs on the fused maps ([N, C, H, W] per level, main level first) -> per level objectness
        [N, M_l], deltas [N, M_l, 4] and anchors [M_l, 4] (location-major, as ``anchor_grid``)."""
        maps = [features] if isinstance(features, Tensor) else list(features)
        if len(maps) != 1 + self.fine:
            raise ValueError(f"the RPN has {1 + self.fine} level(s), got {len(maps)} fused map(s)")
        obj, deltas = self._level(self.conv, self.objectness, self.deltas, maps[0])
        h, w = maps[0].shape[-2:]
        anchors = [anchor_grid(self.base_anchors, self.stride, h, w, self.anchor_offset)]
        if not self.fine:
            return [obj], [deltas], anchors
        fobj, fdeltas = self._level(self.fine_conv, self.fine_objectness, self.fine_deltas, maps[1])
        fh, fw = maps[1].shape[-2:]
        # the offset in pixels scales with the stride (a centre at half a cell stays at half a cell)
        anchors.append(anchor_grid(self.fine_base_anchors, self.fine_stride, fh, fw, self.anchor_offset / 2))
        return [obj, fobj], [deltas, fdeltas], anchors

    def level_top_n(self, mode: str) -> list[int]:
        """Anchors each level gives to the NMS, main level first."""
        return [self.pre_nms_top_n[mode]] + ([self.fine_pre_nms_top_n[mode]] if self.fine else [])

    def propose(self, features: Tensor | list[Tensor], image_sizes: Tensor) -> Proposals:
        """Inference: fused maps [N, C, H, W] (one per level) and image sizes [N, 2] (or [1, 2] for branches of
        one image) -> ``Proposals`` (boxes XYXY in resized pixels, branch, objectness, rank within the branch),
        branch-major and by objectness within one."""
        objectness, deltas, anchors = self.predict(features)
        return self.select_proposals(anchors, objectness, deltas, image_sizes, "train" if self.training else "test")

    def forward(
        self,
        features: Tensor | list[Tensor],
        image_sizes: Tensor,
        gt_boxes: list[Tensor] | None = None,
    ) -> tuple[list[Tensor], dict[str, Tensor]]:
        """Propose boxes for every branch (training, or inference with losses).

        Args:
            features: fused maps, [N, C, H, W] one per branch, for each level (a list, main level first).
            image_sizes: [N, 2] (height, width) of each branch's resized query, before padding.
            gt_boxes: per branch, [n_i, 4] XYXY in resized pixels; an empty tensor marks a negative branch whose
                anchors are all background. None at inference.

        Returns:
            (proposals, losses): per branch [P_i, 4] XYXY boxes sorted by objectness (detached), and
            ``loss_rpn_cls`` / ``loss_rpn_box`` when gt_boxes is given (else empty).
        """
        objectness, deltas, anchors = self.predict(features)
        mode = "train" if self.training else "test"
        # Faster R-CNN does not backprop through the proposals' coordinates.
        selected = self.select_proposals(anchors, [o.detach() for o in objectness], [d.detach() for d in deltas],
                                         image_sizes, mode)
        objectness, deltas, anchors = torch.cat(objectness, 1), torch.cat(deltas, 1), torch.cat(anchors)
        n = objectness.shape[0]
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
        self, anchors: list[Tensor], objectness: list[Tensor], deltas: list[Tensor], image_sizes: Tensor, mode: str
    ) -> Proposals:
        """Top-k per level, decode, clip, drop tiny boxes, NMS over the levels together and top-k again, for all
        branches at once.

        Tensor operations only (no loop over branches, no ``.tolist()``), so the ONNX class graph traces this same
        method: per level objectness [N, M_l], deltas [N, M_l, 4], anchors [M_l, 4] (``predict``), image_sizes
        [N, 2] or [1, 2] -> ``Proposals`` [P].
        """
        # a constant when traced: the test-time short side (>= 100 px) gives far more anchors than pre_nms_top_n,
        # which the ONNX engine checks before it runs the graph. Each level its own top-n: the stride-8 level
        # has 4x the anchors and would otherwise crowd out the large objects' level.
        tops = [o.topk(min(t, o.shape[1]), dim=1) for o, t in zip(objectness, self.level_top_n(mode))]
        if len(tops) == 1:
            scores, idx = tops[0]  # [N, k], descending
            deltas_all, anchors_all = deltas[0], anchors[0]
        else:
            # one score order over the levels, for the NMS and the per-branch cap
            offset = anchors[0].shape[0]
            scores, order = torch.cat([t.values for t in tops], 1).sort(dim=1, descending=True)
            idx = torch.cat([tops[0].indices, tops[1].indices + offset], 1).gather(1, order)
            deltas_all, anchors_all = torch.cat(deltas, 1), torch.cat(anchors)
        n, k = idx.shape
        boxes = self.box_coder.decode_single(
            deltas_all.gather(1, idx[..., None].expand(-1, -1, 4)).reshape(-1, 4), anchors_all[idx.reshape(-1)]
        ).reshape(n, k, 4)
        boxes = clip_boxes(boxes, image_sizes[:, None])
        # remove_small_boxes' rule; a dropped box suppresses nothing, as when it is removed before the NMS
        wh = boxes[..., 2:] - boxes[..., :2]
        small = (wh[..., 0] < self.min_box_size) | (wh[..., 1] < self.min_box_size)
        scores = torch.where(small, torch.full_like(scores, DROPPED), scores)
        kept = nms_within_rows(boxes, scores, self.nms_thresh) > 0  # [N, k]
        post, quota = self.post_nms_top_n[mode], (self.fine_quota[mode] if len(tops) > 1 else 0)
        if quota:
            # the stride-8 level's first ``quota`` survivors are kept, the rest of the cap is filled in score
            # order (running counts along each score-sorted row, no sort: the ONNX graph traces this too)
            fine = kept & (idx >= offset)
            reserved = fine & (torch.cumsum(fine.long(), dim=1) <= quota)
            rest = kept & ~reserved
            room = post - reserved.long().sum(dim=1, keepdim=True)
            kept = reserved | (rest & (torch.cumsum(rest.long(), dim=1) <= room))
        # the per-branch cap without a sort: a running count of survivors along each score-sorted row
        rank = torch.cumsum(kept.long(), dim=1) - 1
        chosen = (kept & (rank < post)).reshape(-1).nonzero().squeeze(1)
        return Proposals(boxes.reshape(-1, 4)[chosen], chosen // k, scores.reshape(-1)[chosen],
                         rank.reshape(-1)[chosen])


__all__ = ["SupportGuidedRPN", "anchor_grid"]
