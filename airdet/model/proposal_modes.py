"""The inference stages after the backbone in each proposal mode (``AirDet.proposals``): per-class proposals, proposals
shared by all classes (``shared_proposals``), and one class-agnostic proposal network per frame
(``agnostic_proposals``). ``ProposalModes`` is a part of ``AirDet``: its methods read the model's own modules
(fusion, RPN, ROI heads, the agnostic proposer) and settings, and every engine composes them (the ONNX class graph
traces ``infer_flat`` unchunked).
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch.profiler import record_function

from ..structures import ClassPrototypes
from .shared_proposals import (Proposals, agnostic_kernels, class_filter, pool_proposals, proposer_pairs,
                               rank_by_rois, rank_classes)


def chunks(n: int, size: int) -> list[tuple[slice, int]]:
    """(slice, start) pairs covering n items ``size`` at a time; ``size`` 0 gives one ``slice(None)``, which a trace
    keeps for any n (the ONNX class graph runs unchunked)."""
    if size <= 0:
        return [(slice(None), 0)]
    return [(slice(s, s + size), s) for s in range(0, n, size)]


class ProposalModes:
    """``AirDet``'s stages from the fused maps to the flat detections, in each proposal mode (a mixin of ``AirDet``:
    ``self`` is the model)."""

    def infer_flat(self, maps: dict[str, Tensor], sources: tuple[Tensor, ...], image_sizes: Tensor,
                   prototypes: ClassPrototypes, query_index: Tensor, score_threshold: float | Tensor,
                   chunked: bool = True) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Every stage after the backbone, in ``self.proposals`` mode: the fusion's query maps {level: [B, C, h, w]}
        (B = 1 broadcasts to every branch), ``query_sources``, image_sizes [B, 2], N branch prototypes, query_index
        [N] -> ``RelationROIHeads.postprocess``' flat detections (boxes in resized pixels). ``chunked=False`` runs
        each stage once over everything: the form the ONNX class graph traces."""
        if self.proposals == "shared":
            return self.infer_shared(maps, sources, image_sizes, prototypes, query_index, score_threshold, chunked)
        if self.proposals == "agnostic":
            return self.infer_agnostic(maps, image_sizes, sources, prototypes, query_index, score_threshold, chunked)
        bc, rc = (self.branch_chunk, self.roi_chunk) if chunked else (0, 0)
        p = self.propose_branches(maps, prototypes.rpn_kernels, query_index, image_sizes, bc)
        boxes, roi_branch = p.boxes, p.branch
        rois = torch.cat([query_index[roi_branch, None].to(boxes.dtype), boxes], dim=1)
        logits, deltas = self.score_rois(sources, rois, prototypes.roi, roi_branch, rc)
        with record_function("airdet.head"), record_function("airdet.postprocess"):
            return self.roi_heads.postprocess(logits, deltas, boxes, roi_branch, query_index[roi_branch], image_sizes,
                                              score_threshold)

    def propose_branches(self, maps: dict[str, Tensor], kernels: dict[str, Tensor], query_index: Tensor,
                         image_sizes: Tensor, branch_chunk: int) -> Proposals:
        """Support-guided fusion and RPN of N branches (kernels {level: [N, C]}, query_index [N] into the maps'
        images; maps with one image broadcast to every branch), ``branch_chunk`` at a time: their ``Proposals``,
        branch indexing the N."""
        one_image = maps["res4"].shape[0] == 1
        parts = []
        for sl, start in chunks(len(query_index), branch_chunk):
            qi = query_index[sl]
            with record_function("airdet.fusion"):
                fused = self.fuse(maps, {lv: k[sl] for lv, k in kernels.items()}, None if one_image else qi)
            with record_function("airdet.rpn"):
                p = self.rpn.propose(fused, image_sizes[qi])
            parts.append(p._replace(branch=p.branch + start))
            del fused  # the chunk's fused maps are its largest temporaries
        return Proposals(*(torch.cat(x) for x in zip(*parts)))

    def score_rois(self, sources: tuple[Tensor, ...], rois: Tensor, prototypes: Tensor, roi_branch: Tensor,
                   roi_chunk: int) -> tuple[Tensor, Tensor]:
        """Pool rois [R, 5] from ``sources`` and score each against its branch's prototype, ``roi_chunk`` at a time:
        logits [R, 2], deltas [R, 4]."""
        logits, deltas = [rois.new_zeros(0, 2)], [rois.new_zeros(0, 4)]
        for sl, _ in chunks(len(rois), roi_chunk):
            with record_function("airdet.pooling"):
                roi_feats, query_terms = self.pool_query(sources, rois[sl])
            with record_function("airdet.head"):
                lg, dl = self.roi_heads.score(roi_feats, query_terms, prototypes, roi_branch[sl])
            logits.append(lg)
            deltas.append(dl)
        return torch.cat(logits), torch.cat(deltas)

    def infer_shared(self, maps: dict[str, Tensor], sources: tuple[Tensor, ...], image_sizes: Tensor,
                     prototypes: ClassPrototypes, query_index: Tensor, score_threshold: float | Tensor,
                     chunked: bool = True) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``infer_flat`` with proposals shared by all classes (``airdet.model.shared_proposals``)."""
        cfg = self.shared
        bc, rc = (self.branch_chunk, self.roi_chunk) if chunked else (0, 0)
        num_images = image_sizes.shape[0]
        class_desc = prototypes.roi.mean(dim=(2, 3))  # [N, C5]
        # which branches go through fusion and the RPN: all, or the best-matching few and one agnostic per image
        kernels, run_query = prototypes.rpn_kernels, query_index
        run_branch = torch.cumsum(torch.ones_like(query_index), 0) - 1  # 0..N-1 (an arange of len() would freeze N
        # into a trace)
        if cfg.rpn_classes:
            with record_function("airdet.rank_classes"):
                if self.roi_pooling == "shared":
                    keep = rank_classes(sources[0], class_desc, query_index, cfg.rpn_classes)
                else:  # per_roi pooling has no res5 map: res4 against the RPN kernels
                    keep = rank_classes(maps["res4"], prototypes.rpn_kernels["res4"], query_index, cfg.rpn_classes)
                idx = keep.nonzero().squeeze(1)
                agn = agnostic_kernels(prototypes.rpn_kernels, query_index, num_images)
                images = torch.arange(num_images, device=query_index.device)
                kernels = {lv: torch.cat([k[idx], agn[lv]]) for lv, k in prototypes.rpn_kernels.items()}
                run_query = torch.cat([query_index[idx], images])
                run_branch = torch.cat([run_branch[idx], -1 - images])
        run = self.propose_branches(maps, kernels, run_query, image_sizes, bc)
        local = run.branch  # index into the run branches
        props = run._replace(branch=run_branch[local])
        image = run_query[local]
        with record_function("airdet.pool_proposals"):
            cand, pool = pool_proposals(props, image, num_images, cfg.quota, cfg.candidates, cfg.pool_size,
                                        cfg.nms_thresh)
            boxes, pool_image = props.boxes[pool], image[pool]
            voters = cand[props.rank[cand] < cfg.proposer_rank]  # the proposals that make a class a proposer
            prop_roi, prop_branch = proposer_pairs(boxes, pool_image, props.boxes[voters], props.branch[voters],
                                                   image[voters], cfg.nms_thresh)
        roi_feats, query_terms = self.pool_rois(sources, boxes, pool_image, rc)
        return self.score_pool(roi_feats, query_terms, boxes, pool_image, image_sizes, prototypes, query_index,
                               score_threshold, cfg.filter_k, prop_roi, prop_branch, rc)

    def infer_agnostic(self, maps: dict[str, Tensor], image_sizes: Tensor, sources: tuple[Tensor, ...],
                       prototypes: ClassPrototypes, query_index: Tensor, score_threshold: float | Tensor,
                       chunked: bool = True) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``infer_flat`` with the frame's pool from the class-agnostic proposal network: one fusion and one RPN per
        image whatever the class count, each pooled box scored against the ``agnostic_k`` classes most like it.
        ``maps`` holds one map per image ([B, C, h, w], B = len(image_sizes)).

        With ``agnostic_guided`` > 0 (a cascade), the classes that many per image whose prototype is most like one of
        its pooled boxes also propose through their support-guided fusion and RPN: their first
        ``agnostic_guided_proposals`` join the pool, each scored against its own class too."""
        rc = self.roi_chunk if chunked else 0
        with record_function("airdet.agnostic_rpn"):
            p = self.agnostic.propose(maps, image_sizes)
        boxes, pool_image = p.boxes, p.branch
        roi_feats, query_terms = self.pool_rois(sources, boxes, pool_image, rc)
        class_desc = prototypes.roi.mean(dim=(2, 3))
        prop_roi = prop_branch = p.branch[:0]  # no class proposed anything
        if self.agnostic_guided:
            with record_function("airdet.rank_classes"):
                chosen = rank_by_rois(roi_feats.mean(dim=(2, 3)), pool_image, class_desc, query_index,
                                      self.agnostic_guided).nonzero().squeeze(1)
            g = self.propose_branches(maps, {lv: k[chosen] for lv, k in prototypes.rpn_kernels.items()},
                                      query_index[chosen], image_sizes, self.branch_chunk if chunked else 0)
            first = (g.rank < self.agnostic_guided_proposals).nonzero().squeeze(1)
            g_boxes, g_branch = g.boxes[first], chosen[g.branch[first]]
            g_feats, g_terms = self.pool_rois(sources, g_boxes, query_index[g_branch], rc)
            prop_roi = torch.cumsum(torch.ones_like(g_branch), 0) - 1 + boxes.shape[0]  # traceable arange
            prop_branch = g_branch
            boxes, pool_image = torch.cat([boxes, g_boxes]), torch.cat([pool_image, query_index[g_branch]])
            roi_feats = torch.cat([roi_feats, g_feats])
            if query_terms is not None:
                query_terms = tuple(torch.cat([a, b]) for a, b in zip(query_terms, g_terms))
        return self.score_pool(roi_feats, query_terms, boxes, pool_image, image_sizes, prototypes, query_index,
                               score_threshold, self.agnostic_k, prop_roi, prop_branch, rc)

    def pool_rois(self, sources: tuple[Tensor, ...], boxes: Tensor, image: Tensor, roi_chunk: int
                  ) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """``pool_query`` of boxes [R, 4] (resized pixels) of images [R], ``roi_chunk`` at a time."""
        rois = torch.cat([image[:, None].to(boxes.dtype), boxes], dim=1)
        feats, terms = [], []
        for sl, _ in chunks(len(rois), roi_chunk):
            with record_function("airdet.pooling"):
                f, t = self.pool_query(sources, rois[sl])
            feats.append(f)
            terms.append(t)
        return torch.cat(feats), None if terms[0] is None else tuple(torch.cat(x) for x in zip(*terms))

    def score_pool(self, roi_feats: Tensor, query_terms: tuple[Tensor, Tensor] | None, boxes: Tensor,
                   pool_image: Tensor, image_sizes: Tensor, prototypes: ClassPrototypes, query_index: Tensor,
                   score_threshold: float | Tensor, k: int, prop_roi: Tensor, prop_branch: Tensor, roi_chunk: int
                   ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """A frame's pooled boxes [R, 4] (resized pixels; pool_image [R]; ``pool_rois``' features), each scored by
        the relation head against the ``k`` branches its descriptor resembles most (and the given proposer pairs),
        ``roi_chunk`` pairs at a time, then post-processed: ``RelationROIHeads.postprocess``' flat detections."""
        heads = self.roi_heads
        with record_function("airdet.class_filter"):
            pair_roi, pair_branch = class_filter(roi_feats.mean(dim=(2, 3)), prototypes.roi.mean(dim=(2, 3)),
                                                 pool_image, query_index, k, prop_roi, prop_branch)
        logits, deltas = [boxes.new_zeros(0, 2)], [boxes.new_zeros(0, 4)]
        for sl, _ in chunks(len(pair_roi), roi_chunk):
            r = pair_roi[sl]
            with record_function("airdet.head"):
                lg, dl = heads.score(roi_feats[r], None if query_terms is None else (query_terms[0][r], query_terms[1][r]),
                                     prototypes.roi, pair_branch[sl])
            logits.append(lg)
            deltas.append(dl)
        with record_function("airdet.head"), record_function("airdet.postprocess"):
            return heads.postprocess(torch.cat(logits), torch.cat(deltas), boxes[pair_roi], pair_branch,
                                     query_index[pair_branch], image_sizes, score_threshold)
