import torch

from airdet.model.glr import MeanAggregator, ShotsAggregator
from airdet.model.pre import BoxBranch, PrototypeRelationEmbedding
from airdet.model.relation_head import MultiRelationClassifier
from airdet.model.scs import CrossScaleFusion, SingleScaleAttention


def test_glr_with_one_shot_returns_that_shot():
    torch.manual_seed(0)
    glr = ShotsAggregator(channels=8, conv_channels=6, relation_channels=4, mlp_channels=4).eval()
    shot = torch.randn(3, 1, 8, 7, 7)
    torch.testing.assert_close(glr(shot), shot[:, 0])


def test_glr_weights_are_a_softmax_over_shots():
    torch.manual_seed(0)
    glr = ShotsAggregator(8, 6, 4, 4).eval()
    with torch.no_grad():  # make the weights far from uniform
        glr.mlp[2].weight.normal_(std=3.0)
    shots = torch.randn(2, 5, 8, 7, 7)
    w = glr.shot_weights(shots)
    assert w.shape == (2, 5, 1, 7, 7)
    torch.testing.assert_close(w.sum(1), torch.ones(2, 1, 7, 7))
    assert (w.std(dim=1) > 1e-3).any(), "GLR weights collapsed to the mean"
    torch.testing.assert_close(glr(shots), (w * shots).sum(1))
    assert not torch.allclose(glr(shots), MeanAggregator()(shots), atol=1e-4)


def test_pre_is_a_residual():
    torch.manual_seed(0)
    pre = PrototypeRelationEmbedding(channels=8, spatial_size=7, hidden=4).eval()
    rois, proto = torch.randn(5, 8, 7, 7), torch.randn(1, 8, 7, 7)
    k = pre.kernel(proto)
    assert k.shape == (1, 8)
    out = pre(rois, k.expand(5, -1))
    torch.testing.assert_close(out - rois, rois * k[:, :, None, None])
    torch.testing.assert_close(pre(rois, torch.zeros(5, 8)), rois)  # a zero kernel leaves proposals unchanged


def test_box_branch_with_and_without_pre():
    rois, protos, branch = torch.randn(6, 8, 7, 7), torch.randn(2, 8, 7, 7), torch.tensor([0, 0, 0, 1, 1, 1])
    for pre in (PrototypeRelationEmbedding(8, 7, 4), None):
        bb = BoxBranch(8, 7, hidden=16, pre=pre).eval()
        assert bb(rois, protos, branch).shape == (6, 4)
        assert bb.pre is pre


def test_classifier_patch_relation_equals_conv_of_concatenation():
    torch.manual_seed(0)
    head = MultiRelationClassifier(channels=8, global_hidden=16, patch_channels=6, patch_out_channels=10).eval()
    rois, protos, branch = torch.randn(4, 8, 7, 7), torch.randn(2, 8, 7, 7), torch.tensor([0, 1, 1, 0])
    logits = head(rois, protos, branch)
    assert logits.shape == (4, 2)
    split = head.patch_relation(head.query_maps(rois)[1], protos, branch)
    x = torch.relu(head.patch_in(torch.cat([rois, protos[branch]], 1)))
    x = torch.relu(head.patch_mid(torch.nn.functional.avg_pool2d(x, 3, 1)))
    direct = head.patch_logits(torch.relu(head.patch_out(x)).mean((2, 3)))
    torch.testing.assert_close(split, direct)


def test_scs_and_single_scale_shapes():
    q = {"res2": torch.randn(3, 4, 32, 40), "res3": torch.randn(3, 6, 16, 20), "res4": torch.randn(3, 10, 8, 10)}
    k = {"res2": torch.randn(3, 4), "res3": torch.randn(3, 6), "res4": torch.randn(3, 10)}
    scs = CrossScaleFusion((4, 6, 10), fused_channels=8).eval()
    (out,) = scs(q, k)
    assert out.shape == (3, 10, 8, 10)
    (single,) = SingleScaleAttention()(q, k)
    torch.testing.assert_close(single, q["res4"] * k["res4"][:, :, None, None])
    # SCS adds the fused branch on top of the res4 correlation; with scale 0 it reduces to A-RPN's attention.
    with torch.no_grad():
        scs.scale.zero_()
    torch.testing.assert_close(scs(q, k)[0], single)


def test_fine_level_feeds_stride_8_and_keeps_the_stride_16_map():
    q = {"res2": torch.randn(3, 4, 32, 40), "res3": torch.randn(3, 6, 16, 20), "res4": torch.randn(3, 10, 8, 10)}
    k = {"res2": torch.randn(3, 4), "res3": torch.randn(3, 6), "res4": torch.randn(3, 10)}
    torch.manual_seed(0)
    plain = CrossScaleFusion((4, 6, 10), fused_channels=8).eval()
    torch.manual_seed(0)
    fine = CrossScaleFusion((4, 6, 10), fused_channels=8, fine=True).eval()
    coarse, dense = fine(q, k)
    # the stride-16 map is the single-level model's, whatever the second level adds
    torch.testing.assert_close(coarse, plain(q, k)[0])
    assert dense.shape == (3, 6, 16, 20)
    with torch.no_grad():
        fine.fine_scale.zero_()
    torch.testing.assert_close(fine(q, k)[1], q["res3"] * k["res3"][:, :, None, None])
    arpn = SingleScaleAttention(fine=True)
    assert arpn.levels == ("res3", "res4")
    torch.testing.assert_close(arpn(q, k)[1], q["res3"] * k["res3"][:, :, None, None])


def test_every_parameter_is_initialised_finite():
    from tests.conftest import build_tiny

    for preset in ("airdet_lite0", "arpn_lite0"):
        model = build_tiny(preset)
        for name, p in model.named_parameters():
            assert torch.isfinite(p).all(), name
        if preset == "airdet_lite0":  # the release left this scale uninitialised; the preset sets 10
            assert model.fusion.scale.item() == 10.0
    assert build_tiny(extra=["model.scs_init_scale=2.5"]).fusion.scale.item() == 2.5


def test_active_init_starts_glr_as_the_mean_and_pre_as_the_identity_and_both_learn():
    torch.manual_seed(0)
    glr = ShotsAggregator(8, 6, 4, 4, zero_init=True)
    pre = PrototypeRelationEmbedding(8, 7, 4, zero_init=True)
    shots, rois = torch.randn(2, 3, 8, 7, 7), torch.randn(5, 8, 7, 7)
    torch.testing.assert_close(glr(shots), MeanAggregator()(shots))
    kernel = pre.kernel(shots[:1, 0])
    assert torch.equal(kernel, torch.zeros_like(kernel))
    torch.testing.assert_close(pre(rois, kernel.expand(5, -1)), rois)
    # The zero last layers still get a gradient (their inputs are not zero), so both leave their start at once.
    (glr(shots) * torch.randn(2, 8, 7, 7)).sum().backward()
    (pre(rois, pre.kernel(shots[:1, 0]).expand(5, -1)) * torch.randn(5, 8, 7, 7)).sum().backward()
    assert glr.mlp[2].weight.grad.abs().sum() > 0 and pre.relation.mlp[1].weight.grad.abs().sum() > 0
    # The release's init: the last layer's gradient is ~1e-2 x smaller, the first layer's ~1e-2 x too.
    release = ShotsAggregator(8, 6, 4, 4, zero_init=False)
    assert not torch.allclose(release(shots), MeanAggregator()(shots), atol=1e-7)


def test_group_norm_makes_each_branch_independent_of_the_others_in_training():
    # BatchNorm's training statistics mix the branches, prototypes and crops that share a forward, and inference
    # replaces them with running averages; GroupNorm gives every map the same result alone, batched, or in eval.
    torch.manual_seed(0)
    q = {"res2": torch.randn(3, 4, 16, 16), "res3": torch.randn(3, 6, 8, 8), "res4": torch.randn(3, 8, 4, 4)}
    k = {lv: torch.randn(3, v.shape[1]) for lv, v in q.items()}
    one = ({lv: v[:1] for lv, v in q.items()}, {lv: v[:1] for lv, v in k.items()})
    shots = torch.randn(3, 4, 8, 7, 7)
    for norm, independent in (("group", True), ("batch", False)):
        torch.manual_seed(1)
        scs = CrossScaleFusion((4, 6, 8), fused_channels=8, norm=norm).train()
        glr = ShotsAggregator(8, 6, 4, 4, zero_init=False, norm=norm).train()
        pre = PrototypeRelationEmbedding(8, 7, 4, norm=norm).train()
        with torch.no_grad():  # outputs far from their initial mean / zero, so that a difference shows
            glr.mlp[2].weight.normal_(std=3.0)
            for layer in pre.relation.mlp:
                layer.weight.normal_(std=1.0)
            outs = [(scs(q, k)[0][:1], scs(*one)[0]), (glr.shot_weights(shots)[:1], glr.shot_weights(shots[:1])),
                    (pre.kernel(shots[:, 0])[:1], pre.kernel(shots[:1, 0]))]
            scs.eval()
            outs.append((scs(q, k)[0][:1], scs(*one)[0]))
        for batched, alone in outs[:3]:
            assert torch.allclose(batched, alone, atol=1e-5) == independent, norm
        if independent:  # and training computes what inference computes
            torch.testing.assert_close(outs[3][0], outs[0][1], atol=1e-5, rtol=1e-5)
    assert not [m for m in scs.modules() if isinstance(m, torch.nn.GroupNorm)]  # (the last built was "batch")
