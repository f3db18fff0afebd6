"""The authors' released AirDet checkpoint (detectron2 0.2, ``model_final.pth``) <-> this package's modules.

The release's top-level modules and what they are here (names read from its public code; docs/release-weights.md
has the full table):

    backbone.{stem,res2,res3,res4}      -> backbone.{stem,res2,res3,res4}      (detectron2 ResNet, FrozenBN)
    roi_heads.res5                      -> backbone.res5                       (the C4 ROI head)
    apn (SCS: r1, gconv1, r3, v_2)      -> fusion (project3, channel_relation, project4, scale)
    proposal_generator.rpn_head         -> rpn (conv, objectness, deltas)
    fuser (GLR: conv1, conv2, dw_conv, mlp) -> aggregator (conv, relation.joint, relation.separate, mlp)
    roi_heads.box_predictor.locator     -> roi_heads.box_branch (pre.relation, mlp, deltas)   (PRE + box MLP)
    roi_heads.box_predictor.{fc_*,conv_*,cls_score_*} -> roi_heads.classifier

Where the layouts differ the tensors are transformed exactly:

- convolutions with a bias followed by BatchNorm (SCS, GLR, PRE): the bias is folded into the BN's running mean
  (``BN(Wx + b)`` with mean ``m`` is ``BN(Wx)`` with mean ``m - b``), since this package's conv + BN has no bias;
- SCS concatenates (res3, res2) where this package concatenates (res2, res3): the fused channels are permuted
  (halves swapped) through both relation convs, their BNs and the projection to res4 channels;
- the RPN's anchors are size-major in detectron2 and ratio-major here: objectness and delta channels permuted;
- the release's 2-way logits are [foreground, background], this package's [background, foreground]: rows swapped;
- GLR's per-location ``nn.Linear`` layers are 1x1 convolutions here; SCS's scale ``v_2`` is [1] here [].

Each link below states which release tensors make one of ours and how, and how to go back (one valid preimage), so
the same table converts, checks a file's layout, and writes release-layout files for the tests.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

# detectron2 ResNet block counts (res2..res5)
BLOCKS = {50: (3, 4, 6, 3), 101: (3, 4, 23, 3)}
# Release keys that are not weights: the model's pixel statistics; detectron2 may also store the anchor cells.
NON_PARAMETERS = ("pixel_mean", "pixel_std", "proposal_generator.anchor_generator.cell_anchors.0")


@dataclass(frozen=True)
class Link:
    """One tensor of ours made from release tensors: ``ours = to_ours(*release)``; ``to_release(ours)`` inverts it."""

    ours: str
    release: tuple[str, ...]
    to_ours: Callable[..., Tensor]
    to_release: Callable[[Tensor], tuple[Tensor, ...]]
    note: str = ""


def _same(ours: str, release: str) -> Link:
    return Link(ours, (release,), lambda t: t, lambda t: (t,))


def _conv_bn(ours_conv: str, ours_bn: str, rel_conv: str, rel_bn: str, conv_bias: bool,
             out_perm: Tensor | None = None, in_perm: Tensor | None = None) -> list[Link]:
    """A conv (+ bias) + BatchNorm2d pair; optional output / input channel permutations (ours[o] = release[perm[o]])."""

    def po(t: Tensor) -> Tensor:
        return t if out_perm is None else t[out_perm]

    def inv_o(t: Tensor) -> Tensor:
        return t if out_perm is None else t[torch.argsort(out_perm)]

    def weight_to_ours(w: Tensor) -> Tensor:
        w = po(w)
        return w if in_perm is None else w[:, in_perm]

    def weight_to_release(w: Tensor) -> tuple[Tensor]:
        if in_perm is not None:
            w = w[:, torch.argsort(in_perm)]
        return (inv_o(w),)

    links = [Link(f"{ours_conv}.weight", (f"{rel_conv}.weight",), weight_to_ours, weight_to_release)]
    for p in ("weight", "bias", "running_var"):
        links.append(Link(f"{ours_bn}.{p}", (f"{rel_bn}.{p}",), po, lambda t: (inv_o(t),)))
    if conv_bias:
        links.append(Link(f"{ours_bn}.running_mean", (f"{rel_bn}.running_mean", f"{rel_conv}.bias"),
                          lambda m, b: po(m - b), lambda m: (inv_o(m), torch.zeros_like(m)),
                          note="conv bias folded into the BN running mean"))
    else:
        links.append(Link(f"{ours_bn}.running_mean", (f"{rel_bn}.running_mean",), po, lambda t: (inv_o(t),)))
    links.append(_same(f"{ours_bn}.num_batches_tracked", f"{rel_bn}.num_batches_tracked"))
    return links


def _frozen_conv_bn(ours_conv: str, ours_bn: str, rel_conv: str) -> list[Link]:
    """detectron2's Conv2d with a FrozenBatchNorm2d ``norm`` child (no bias, no batch counter)."""
    links = [_same(f"{ours_conv}.weight", f"{rel_conv}.weight")]
    links += [_same(f"{ours_bn}.{p}", f"{rel_conv}.norm.{p}") for p in ("weight", "bias", "running_mean", "running_var")]
    return links


def backbone_links(depth: int) -> list[Link]:
    links = _frozen_conv_bn("backbone.stem.0", "backbone.stem.1", "backbone.stem.conv1")
    for stage, blocks in zip(range(2, 6), BLOCKS[depth]):
        rel = "roi_heads.res5" if stage == 5 else f"backbone.res{stage}"
        for b in range(blocks):
            for i in (1, 2, 3):
                links += _frozen_conv_bn(f"backbone.res{stage}.{b}.conv{i}", f"backbone.res{stage}.{b}.bn{i}",
                                         f"{rel}.{b}.conv{i}")
            if b == 0:
                links += _frozen_conv_bn(f"backbone.res{stage}.0.downsample.0", f"backbone.res{stage}.0.downsample.1",
                                         f"{rel}.0.shortcut")
    return links


def _half_swap(n: int) -> Tensor:
    return torch.cat([torch.arange(n // 2, n), torch.arange(n // 2)])


def scs_links(c2: int, fused: int) -> list[Link]:
    # ours: R_c(res2, res3) over cat(res2, res3); release: over cat(res3, res2). With our fused channel o taken from
    # the release's channel swap[o], each of our grouped conv's halves sees the input its release twin sees.
    swap = _half_swap(fused)
    links = _conv_bn("fusion.project3.0", "fusion.project3.1", "apn.r1.conv.0", "apn.r1.conv.1", True)
    links += _conv_bn("fusion.channel_relation.joint.0", "fusion.channel_relation.joint.1", "apn.gconv1.conv_g.0",
                      "apn.gconv1.conv_g.1", True, out_perm=swap, in_perm=_half_swap(2 * c2))
    links += _conv_bn("fusion.channel_relation.separate.0", "fusion.channel_relation.separate.1", "apn.gconv1.conv.0",
                      "apn.gconv1.conv.1", True, out_perm=swap)
    proj = _conv_bn("fusion.project4.0", "fusion.project4.1", "apn.r3.conv.0", "apn.r3.conv.1", True)
    proj[0] = Link("fusion.project4.0.weight", ("apn.r3.conv.0.weight",), lambda w: w[:, swap],
                   lambda w: (w[:, torch.argsort(swap)],), note="input channels permuted with the fused map")
    links += proj
    links.append(Link("fusion.scale", ("apn.v_2",), lambda t: t.reshape(()), lambda t: (t.reshape(1),)))
    return links


def rpn_links(num_sizes: int, num_ratios: int) -> list[Link]:
    # anchor a here (ratio-major) is anchor size * num_ratios + ratio in detectron2 (size-major)
    a = torch.arange(num_sizes * num_ratios)
    d2 = (a % num_sizes) * num_ratios + a // num_sizes
    d2_deltas = (d2[:, None] * 4 + torch.arange(4)).reshape(-1)
    rel = "proposal_generator.rpn_head"
    links = [_same("rpn.conv.weight", f"{rel}.conv.weight"), _same("rpn.conv.bias", f"{rel}.conv.bias")]
    for ours, name, perm in (("objectness", "objectness_logits", d2), ("deltas", "anchor_deltas", d2_deltas)):
        inv = torch.argsort(perm)
        for p in ("weight", "bias"):
            links.append(Link(f"rpn.{ours}.{p}", (f"{rel}.{name}.{p}",), lambda t, perm=perm: t[perm],
                              lambda t, inv=inv: (t[inv],), note="anchors: detectron2 size-major -> ratio-major"))
    return links


def glr_links() -> list[Link]:
    links = _conv_bn("aggregator.conv.0", "aggregator.conv.1", "fuser.conv1.0", "fuser.conv1.1", True)
    links += _conv_bn("aggregator.relation.joint.0", "aggregator.relation.joint.1", "fuser.conv2.0", "fuser.conv2.1", True)
    links += _conv_bn("aggregator.relation.separate.0", "aggregator.relation.separate.1", "fuser.dw_conv.0",
                      "fuser.dw_conv.1", True)
    for i in (0, 2):  # nn.Linear per location -> 1x1 conv
        links.append(Link(f"aggregator.mlp.{i}.weight", (f"fuser.mlp.{i}.weight",), lambda w: w[:, :, None, None],
                          lambda w: (w[:, :, 0, 0],), note="Linear -> 1x1 conv"))
        links.append(_same(f"aggregator.mlp.{i}.bias", f"fuser.mlp.{i}.bias"))
    return links


def head_links() -> list[Link]:
    bp = "roi_heads.box_predictor"
    loc = f"{bp}.locator"
    links = _conv_bn("roi_heads.box_branch.pre.relation.conv.0", "roi_heads.box_branch.pre.relation.conv.1",
                     f"{loc}.conv1.0", f"{loc}.conv1.1", True)
    for i in (0, 1):
        for p in ("weight", "bias"):
            links.append(_same(f"roi_heads.box_branch.pre.relation.mlp.{i}.{p}", f"{loc}.support_fc.{i}.{p}"))
    for ours, rel in (("mlp.1", "mlp.0"), ("mlp.3", "mlp.2"), ("deltas", "loc_fc")):
        for p in ("weight", "bias"):
            links.append(_same(f"roi_heads.box_branch.{ours}.{p}", f"{loc}.{rel}.{p}"))
    c = "roi_heads.classifier"
    for ours, rel in (("global_mlp.0", "fc_1"), ("global_mlp.2", "fc_2")):
        for p in ("weight", "bias"):
            links.append(_same(f"{c}.{ours}.{p}", f"{bp}.{rel}.{p}"))
    links.append(_same(f"{c}.local_conv.weight", f"{bp}.conv_cor.weight"))
    for ours, rel in (("patch_in", "conv_1"), ("patch_mid", "conv_2"), ("patch_out", "conv_3")):
        links.append(_same(f"{c}.{ours}.weight", f"{bp}.{rel}.weight"))
    flip = torch.tensor([1, 0])
    for ours, rel in (("global_logits", "cls_score_fc"), ("local_logits", "cls_score_cor"),
                      ("patch_logits", "cls_score_pr")):
        for p in ("weight", "bias"):
            links.append(Link(f"{c}.{ours}.{p}", (f"{bp}.{rel}.{p}",), lambda t: t[flip], lambda t: (t[flip],),
                              note="logits [fg, bg] -> [bg, fg]"))
    return links


# Parameters of ours with no release tensor: the release's patch-relation convs have no bias.
ZERO_FILLED = ("roi_heads.classifier.patch_in.bias", "roi_heads.classifier.patch_mid.bias",
               "roi_heads.classifier.patch_out.bias")


def release_links(depth: int = 101, c2: int = 256, fused: int = 512, num_sizes: int = 5, num_ratios: int = 3
                  ) -> list[Link]:
    """Every link of the release's AirDet at ResNet-``depth`` (c2: res2 channels; fused: SCS's R_c width, 512 as
    released; the RPN's anchor sizes and ratios)."""
    return (backbone_links(depth) + scs_links(c2, fused) + rpn_links(num_sizes, num_ratios) + glr_links()
            + head_links())


def to_release(ours: dict[str, Tensor], links: list[Link]) -> dict[str, Tensor]:
    """This package's state dict -> the release's layout (the tests write release files with it)."""
    out: dict[str, Tensor] = {}
    for link in links:
        for key, t in zip(link.release, link.to_release(ours[link.ours])):
            if key in out:
                raise AssertionError(f"two links write {key}")  # a bug in the table
            out[key] = t.clone()
    return out


def from_release(release: dict[str, Tensor], links: list[Link], ours_template: dict[str, Tensor]
                 ) -> tuple[dict[str, Tensor], dict]:
    """The release's state dict -> this package's, checked against ``ours_template`` (a built model's state dict).

    Returns (state dict, report) with the report's ``mapped`` / ``total`` release keys, ``unmapped`` release keys,
    ``zero_filled`` and ``left_at_init`` parameters of ours.
    """
    out: dict[str, Tensor] = {}
    used: set[str] = set()
    for link in links:
        t = link.to_ours(*(release[k].float() if release[k].is_floating_point() else release[k]
                           for k in link.release))
        want = ours_template[link.ours]
        if tuple(t.shape) != tuple(want.shape):
            raise ValueError(f"{link.release[0]}: shape {tuple(release[link.release[0]].shape)} gives "
                             f"{tuple(t.shape)} for {link.ours}, which needs {tuple(want.shape)}")
        out[link.ours] = t.to(want.dtype)
        used.update(link.release)
    for key in ZERO_FILLED:
        if key in ours_template:
            out[key] = torch.zeros(ours_template[key].shape, dtype=ours_template[key].dtype)
    left = sorted(k for k in ours_template if k not in out)
    unmapped = sorted(k for k in release if k not in used and k not in NON_PARAMETERS)
    return out, {"mapped": len(used), "total": len(release), "unmapped": unmapped,
                 "zero_filled": [k for k in ZERO_FILLED if k in ours_template], "left_at_init": left,
                 "non_parameters": sorted(k for k in release if k in NON_PARAMETERS)}


def check_layout(release: dict[str, Tensor], expected: dict[str, tuple[int, ...]], what: str) -> None:
    """Refuse a file whose keys or shapes are not the release's, naming the first mismatches."""
    missing = [k for k in expected if k not in release]
    extra = [k for k in release if k not in expected and k not in NON_PARAMETERS]
    shapes = [f"{k} {tuple(release[k].shape)} (expected {expected[k]})" for k in expected
              if k in release and tuple(release[k].shape) != expected[k]]
    if missing or extra or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys, first: {', '.join(missing[:5])}")
        if extra:
            parts.append(f"{len(extra)} unexpected keys, first: {', '.join(extra[:5])}")
        if shapes:
            parts.append(f"{len(shapes)} shape mismatches, first: {'; '.join(shapes[:5])}")
        raise ValueError(f"{what} does not have the released AirDet's layout: " + "; ".join(parts))
