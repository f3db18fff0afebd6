"""Converting the authors' released files: the AirDet checkpoint and detectron2's MSRA ImageNet backbone.

The real files cannot be downloaded here; these tests write files with the release's key names, shapes and
containers, and check the converted modules against small reference implementations of what the release computes
(written from the facts in docs/release-weights.md, with the release's tensors as they are stored).
"""
import os
import pickle
import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from airdet.build import build_model
from airdet.checkpoint import load_checkpoint
from airdet.cli import main
from airdet.config import load_config
from airdet.convert import release as rel
from airdet.convert.files import ConversionError, convert_msra, convert_release, msra_names
from airdet.convert.safe_pickle import UnsafePickleError, load_array_pickle
from airdet.model.backbones.resnet_c4 import ResNetC4
from airdet.model.glr import ShotsAggregator
from airdet.model.pre import BoxBranch, PrototypeRelationEmbedding
from airdet.model.relation_head import MultiRelationClassifier
from airdet.model.rpn import SupportGuidedRPN
from airdet.model.scs import CrossScaleFusion

SMALL = ["model.input.min_size_test=128", "model.input.max_size=192", "model.rpn.post_nms_top_n_test=20"]


def _randomise(module: torch.nn.Module, seed: int = 0) -> None:
    """Non-trivial BN statistics and biases, so a mapping error cannot hide behind zeros and ones."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in module.state_dict(keep_vars=True).items():  # parameters and persistent buffers
            if not t.is_floating_point():
                continue
            if name.endswith("running_var"):
                t.uniform_(0.5, 1.5, generator=g)
            elif name.endswith(("running_mean", "bias")) or t.dim() <= 1:
                t.normal_(0, 0.1, generator=g)
            else:
                t.normal_(0, 0.05, generator=g)


def _release_tensors(module: torch.nn.Module, links: list[rel.Link], prefix: str) -> dict:
    """The release's tensors of the links under ``prefix`` (ours named relative to ``module``)."""
    ours = {f"{prefix}{k}": v for k, v in module.state_dict().items()}
    return rel.to_release(ours, [lk for lk in links if lk.ours.startswith(prefix)])


def _bn(x, r, p):
    return F.batch_norm(x, r[f"{p}.running_mean"], r[f"{p}.running_var"], r[f"{p}.weight"], r[f"{p}.bias"], False)


def _conv_bn_relu(x, r, conv, bn, **kw):
    return F.relu(_bn(F.conv2d(x, r[f"{conv}.weight"], r.get(f"{conv}.bias"), **kw), r, bn))


def test_scs_matches_the_release_apn():
    c2, c3, c4, fused = 8, 16, 32, 16
    ours = CrossScaleFusion((c2, c3, c4), fused, 1.7, downsample="bicubic").eval()
    _randomise(ours)
    r = _release_tensors(ours, rel.scs_links(c2, fused), "fusion.")
    for k in [k for k in r if k.endswith(".bias") and ".conv.0" in k or k.endswith("conv_g.0.bias")]:
        r[k] = torch.randn_like(r[k]) * 0.1  # the release's convs have biases: fold them back in
    back, _ = rel.from_release(r, [lk for lk in rel.scs_links(c2, fused)],
                               {f"fusion.{k}": v for k, v in ours.state_dict().items()})
    ours.load_state_dict({k[len("fusion."):]: v for k, v in back.items()})
    g = torch.Generator().manual_seed(1)
    q = {"res2": torch.randn(2, c2, 24, 32, generator=g), "res3": torch.randn(2, c3, 12, 16, generator=g),
         "res4": torch.randn(2, c4, 6, 8, generator=g)}
    k = {lv: torch.randn(2, q[lv].shape[1], generator=g) for lv in q}
    with torch.no_grad():
        (got,) = ours(q, k)
        # the release's APN: correlations, r1 (nearest up, conv) on res3, cat(res3, res2), GConv, r3 (bicubic, conv)
        corr = {lv: q[lv] * k[lv][:, :, None, None] for lv in q}
        up = F.interpolate(corr["res3"], size=corr["res2"].shape[-2:], mode="nearest")
        x = torch.cat([_conv_bn_relu(up, r, "apn.r1.conv.0", "apn.r1.conv.1"), corr["res2"]], 1)
        x = (_conv_bn_relu(x, r, "apn.gconv1.conv.0", "apn.gconv1.conv.1", groups=2)
             + _conv_bn_relu(x, r, "apn.gconv1.conv_g.0", "apn.gconv1.conv_g.1"))
        x = F.interpolate(x, size=corr["res4"].shape[-2:], mode="bicubic")
        want = _conv_bn_relu(x, r, "apn.r3.conv.0", "apn.r3.conv.1") * r["apn.v_2"] + corr["res4"]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_glr_matches_the_release_fuser():
    c = 16
    ours = ShotsAggregator(c, c, 8, 8, logit_relu=True).eval()
    _randomise(ours)
    links = rel.glr_links()
    r = _release_tensors(ours, links, "aggregator.")
    for key in ("fuser.conv1.0.bias", "fuser.conv2.0.bias", "fuser.dw_conv.0.bias"):
        r[key] = torch.randn_like(r[key]) * 0.1
    back, _ = rel.from_release(r, links, {f"aggregator.{k}": v for k, v in ours.state_dict().items()})
    ours.load_state_dict({k[len("aggregator."):]: v for k, v in back.items()})
    shots = torch.randn(1, 5, c, 7, 7, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        got = ours(shots)[0]
        s = shots[0]
        x = _conv_bn_relu(s, r, "fuser.conv1.0", "fuser.conv1.1")
        x = torch.cat([x, x.mean(0, keepdim=True).expand_as(x)], 1)
        x = (_conv_bn_relu(x, r, "fuser.conv2.0", "fuser.conv2.1")
             + _conv_bn_relu(x, r, "fuser.dw_conv.0", "fuser.dw_conv.1", groups=2)).permute(0, 2, 3, 1)
        att = F.relu(F.linear(F.relu(F.linear(x, r["fuser.mlp.0.weight"], r["fuser.mlp.0.bias"])),
                              r["fuser.mlp.2.weight"], r["fuser.mlp.2.bias"])).softmax(dim=0)
        want = (att.permute(0, 3, 1, 2) * s).sum(0)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_head_matches_the_release_box_predictor():
    """Classifier (global + local sum + patch, logits [fg, bg]) and the locator (PRE + box MLP)."""
    c, a = 16, 7
    classifier = MultiRelationClassifier(c, 12, 8, c, local_reduce="sum").eval()
    box = BoxBranch(c, a, 10, PrototypeRelationEmbedding(c, a, 6)).eval()
    for m in (classifier, box):
        _randomise(m)
    with torch.no_grad():
        for p in ("patch_in", "patch_mid", "patch_out"):
            getattr(classifier, p).bias.zero_()  # the release has none
    ours = {f"roi_heads.classifier.{k}": v for k, v in classifier.state_dict().items()}
    ours.update({f"roi_heads.box_branch.{k}": v for k, v in box.state_dict().items()})
    links = rel.head_links()
    r = rel.to_release(ours, links)
    r["roi_heads.box_predictor.locator.conv1.0.bias"] = torch.randn(c) * 0.1
    back, report = rel.from_release(r, links, ours)
    classifier.load_state_dict({k.split("classifier.", 1)[1]: v for k, v in back.items() if ".classifier." in k})
    box.load_state_dict({k.split("box_branch.", 1)[1]: v for k, v in back.items() if ".box_branch." in k})
    assert report["unmapped"] == [] and sorted(report["zero_filled"]) == sorted(rel.ZERO_FILLED)
    g = torch.Generator().manual_seed(3)
    rois, proto = torch.randn(6, c, a, a, generator=g), torch.randn(1, c, a, a, generator=g)
    branch = torch.zeros(6, dtype=torch.long)
    bp = "roi_heads.box_predictor"
    with torch.no_grad():
        fg = classifier(rois, proto, branch).softmax(1)[:, 1]
        deltas = box(rois, proto, branch)
        # the release's FsodFastRCNNOutputLayers.forward and LocatorNet
        q_fc, s_fc = rois.mean((2, 3)), proto.mean((2, 3)).expand(6, c)
        h = F.relu(F.linear(torch.cat([q_fc, s_fc], 1), r[f"{bp}.fc_1.weight"], r[f"{bp}.fc_1.bias"]))
        h = F.relu(F.linear(h, r[f"{bp}.fc_2.weight"], r[f"{bp}.fc_2.bias"]))
        logit = F.linear(h, r[f"{bp}.cls_score_fc.weight"], r[f"{bp}.cls_score_fc.bias"])
        qc, sc = F.conv2d(rois, r[f"{bp}.conv_cor.weight"]), F.conv2d(proto, r[f"{bp}.conv_cor.weight"])
        cor = F.relu(F.conv2d(qc, sc.permute(1, 0, 2, 3), groups=c)).flatten(1)
        logit = logit + F.linear(cor, r[f"{bp}.cls_score_cor.weight"], r[f"{bp}.cls_score_cor.bias"])
        x = F.relu(F.conv2d(torch.cat([rois, proto.expand_as(rois)], 1), r[f"{bp}.conv_1.weight"]))
        x = F.relu(F.conv2d(F.avg_pool2d(x, 3, 1), r[f"{bp}.conv_2.weight"]))
        x = F.avg_pool2d(F.relu(F.conv2d(x, r[f"{bp}.conv_3.weight"])), 3, 1).flatten(1)
        logit = logit + F.linear(x, r[f"{bp}.cls_score_pr.weight"], r[f"{bp}.cls_score_pr.bias"])
        loc = f"{bp}.locator"
        z = _conv_bn_relu(proto, r, f"{loc}.conv1.0", f"{loc}.conv1.1", padding=1).flatten(2)
        k = F.linear(F.linear(z, r[f"{loc}.support_fc.0.weight"], r[f"{loc}.support_fc.0.bias"]),
                     r[f"{loc}.support_fc.1.weight"], r[f"{loc}.support_fc.1.bias"])  # [1, C, 1]
        x = (rois * k[0, :, :, None] + rois).flatten(1)
        x = F.relu(F.linear(x, r[f"{loc}.mlp.0.weight"], r[f"{loc}.mlp.0.bias"]))
        x = F.relu(F.linear(x, r[f"{loc}.mlp.2.weight"], r[f"{loc}.mlp.2.bias"]))
        want_deltas = F.linear(x, r[f"{loc}.loc_fc.weight"], r[f"{loc}.loc_fc.bias"])
    torch.testing.assert_close(fg, logit.softmax(1)[:, 0], rtol=1e-5, atol=1e-6)  # release: class 0 = foreground
    torch.testing.assert_close(deltas, want_deltas, rtol=1e-5, atol=1e-6)


def test_rpn_matches_detectron2s_anchor_layout():
    sizes, ratios = (32, 64, 128, 256, 512), (0.5, 1.0, 2.0)
    rpn = SupportGuidedRPN(8, sizes, ratios, 16, 0.7, 0.3, 256, 0.5, {"test": 100}, {"test": 50}, 0.7,
                           round_anchors=False).eval()
    _randomise(rpn)
    links = rel.rpn_links(len(sizes), len(ratios))
    r = _release_tensors(rpn, links, "rpn.")
    x = torch.randn(1, 8, 3, 4, generator=torch.Generator().manual_seed(4))
    head = "proposal_generator.rpn_head"
    with torch.no_grad():
        t = F.relu(rpn.conv(x))
        ours_logits = rpn.objectness(t).permute(0, 2, 3, 1).reshape(-1)
        ours_deltas = rpn.deltas(t).reshape(1, -1, 4, 3, 4).permute(0, 3, 4, 1, 2).reshape(-1, 4)
        from airdet.model.rpn import anchor_grid

        ours_anchors = anchor_grid(rpn.base_anchors, 16, 3, 4)
        t = F.relu(F.conv2d(x, r[f"{head}.conv.weight"], r[f"{head}.conv.bias"], padding=1))
        d2_logits = F.conv2d(t, r[f"{head}.objectness_logits.weight"], r[f"{head}.objectness_logits.bias"])
        d2_deltas = F.conv2d(t, r[f"{head}.anchor_deltas.weight"], r[f"{head}.anchor_deltas.bias"])
    # detectron2's cell anchors: for each size, for each ratio (h / w), no rounding; then every location
    cells = []
    for s in sizes:
        for ar in ratios:
            w = (s * s / ar) ** 0.5
            cells.append([-w / 2, -ar * w / 2, w / 2, ar * w / 2])
    d2 = []
    for i in range(3):
        for j in range(4):
            for a, cell in enumerate(cells):
                box = [cell[0] + 16 * j, cell[1] + 16 * i, cell[2] + 16 * j, cell[3] + 16 * i]
                d2.append(box + [float(d2_logits[0, a, i, j])] + d2_deltas[0, 4 * a: 4 * a + 4, i, j].tolist())
    ours = torch.cat([ours_anchors, ours_logits[:, None], ours_deltas], 1)
    want = torch.tensor(d2)
    order = lambda m: m[np.lexsort(m[:, :5].numpy().T[::-1].round(3))]  # noqa: E731
    torch.testing.assert_close(order(ours), order(want), rtol=1e-4, atol=1e-4)


@pytest.fixture(scope="module")
def release_file(tmp_path_factory):
    """A full-size detectron2-style release checkpoint (legacy torch.save format, as PyTorch 1.5 wrote it) made
    from a randomised airdet_r101_release model, and that model."""
    cfg = load_config("airdet_r101_release", SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model = build_model(cfg.model, seed=0).eval()
    with torch.no_grad():
        for name, b in model.named_buffers():
            if name.endswith("running_mean"):
                b.normal_(0, 0.05)
            elif name.endswith("running_var"):
                b.uniform_(0.8, 1.2)
        for name in rel.ZERO_FILLED:
            model.get_parameter(name).zero_()
    state = rel.to_release(model.state_dict(), rel.release_links(101))
    state["pixel_mean"] = torch.tensor([103.530, 116.280, 123.675]).view(3, 1, 1)
    state["pixel_std"] = torch.ones(3, 1, 1)
    path = tmp_path_factory.mktemp("release") / "model_final.pth"
    torch.save({"model": state, "iteration": 79999, "scheduler": {"last_epoch": 79999}}, path,
               _use_new_zipfile_serialization=False)
    return path, state, model


def test_release_file_has_the_documented_shapes(release_file):
    _, state, _ = release_file
    shapes = {  # from the release's code (docs/release-weights.md)
        "apn.r1.conv.0.weight": (256, 512, 1, 1), "apn.gconv1.conv.0.weight": (512, 256, 1, 1),
        "apn.r3.conv.0.weight": (1024, 512, 1, 1), "apn.v_2": (1,),
        "proposal_generator.rpn_head.objectness_logits.weight": (15, 1024, 1, 1),
        "proposal_generator.rpn_head.anchor_deltas.weight": (60, 1024, 1, 1),
        "fuser.conv1.0.weight": (2048, 2048, 1, 1), "fuser.conv2.0.weight": (1024, 4096, 1, 1),
        "fuser.dw_conv.0.weight": (1024, 2048, 1, 1), "fuser.mlp.2.weight": (1, 1024),
        "roi_heads.box_predictor.locator.support_fc.0.weight": (2048, 49),
        "roi_heads.box_predictor.locator.mlp.0.weight": (1024, 100352),
        "roi_heads.box_predictor.conv_1.weight": (512, 4096, 1, 1),
        "roi_heads.box_predictor.conv_2.weight": (512, 512, 3, 3),
        "roi_heads.box_predictor.fc_1.weight": (2048, 4096), "roi_heads.box_predictor.cls_score_pr.weight": (2, 2048),
        "roi_heads.res5.0.shortcut.weight": (2048, 1024, 1, 1), "backbone.res4.22.conv3.norm.running_var": (1024,),
    }
    for key, shape in shapes.items():
        assert tuple(state[key].shape) == shape, key
    assert not any(k.startswith("backbone.res5") for k in state)


@pytest.mark.slow
def test_release_conversion_round_trip_and_report(release_file, tmp_path, capsys):
    path, state, model = release_file
    out = tmp_path / "airdet_r101_release.safetensors"
    assert main(["convert", "release", str(path), *SMALL, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"mapped {len(state) - 2} of {len(state)}" in printed and "unmapped: none" in printed
    converted, cfg = load_checkpoint(out)
    assert cfg.name == "airdet_r101_release" and cfg.model.release_numerics
    g = torch.Generator().manual_seed(5)
    images = [torch.rand(3, 120, 160, generator=g)]
    crops, boxes = torch.rand(2, 2, 3, 320, 320, generator=g), torch.tensor([20.0, 30.0, 300.0, 280.0]).expand(2, 2, 4)
    with torch.no_grad():
        want = model.detect(images, model.encode_supports(crops, boxes), score_threshold=0.0)[0]
        got = converted.eval().detect(images, converted.encode_supports(crops, boxes), score_threshold=0.0)[0]
    assert len(want["scores"]) > 0
    for key in ("boxes", "scores", "labels"):
        assert torch.equal(got[key], want[key]), key


def test_release_conversion_refuses_a_renamed_or_reshaped_key(release_file, tmp_path):
    path, state, _ = release_file
    bad = dict(state)
    bad["fuser.conv_1.0.weight"] = bad.pop("fuser.conv1.0.weight")
    torch.save({"model": bad}, tmp_path / "renamed.pth")
    with pytest.raises(ConversionError, match=r"missing keys, first: fuser\.conv1\.0\.weight.*unexpected keys, "
                                              r"first: fuser\.conv_1\.0\.weight"):
        convert_release(tmp_path / "renamed.pth", tmp_path / "x.safetensors")
    (tmp_path / "renamed.pth").unlink()  # ~0.9 GB each: one at a time on disk
    bad = dict(state)
    bad["apn.r3.conv.0.weight"] = bad["apn.r3.conv.0.weight"][:512]
    torch.save(bad, tmp_path / "reshaped.pth")  # a bare state dict is accepted too, and checked the same way
    with pytest.raises(ConversionError, match=r"apn\.r3\.conv\.0\.weight \(512, 512, 1, 1\) \(expected \(1024, 512"):
        convert_release(tmp_path / "reshaped.pth", tmp_path / "x.safetensors")
    (tmp_path / "reshaped.pth").unlink()
    assert not (tmp_path / "x.safetensors").exists()
    torch.save({"model": {"backbone.stem.conv1.weight": torch.zeros(1)}}, tmp_path / "other.pth")
    assert main(["convert", "release", str(tmp_path / "other.pth"), "--out", str(tmp_path / "x.safetensors")]) == 2


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_hostile_pickles_execute_nothing(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"model": {"x": torch.zeros(1)}, "evil": _Payload(marker)}, tmp_path / "evil.pth")
    with pytest.raises(ConversionError, match="not loadable as plain weights"):
        convert_release(tmp_path / "evil.pth", tmp_path / "x.safetensors")
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"conv1_w": np.zeros(1), "x": _Payload(marker)}, protocol=2))
    with pytest.raises(UnsafePickleError, match="posix.system|nt.system"):
        convert_msra(tmp_path / "evil.pkl", tmp_path / "x.safetensors")
    assert main(["convert", "msra", str(tmp_path / "evil.pkl"), "--out", str(tmp_path / "x.safetensors")]) == 2
    (tmp_path / "evil2.pkl").write_bytes(pickle.dumps({"model": {"a": _Payload(marker)}}))
    with pytest.raises(UnsafePickleError):
        convert_release(tmp_path / "evil2.pkl", tmp_path / "x.safetensors")
    assert not marker.exists()


def _msra_blobs(depth: int, seed: int = 0) -> dict:
    from torchvision.models import resnet50, resnet101

    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in (resnet101 if depth == 101 else resnet50)().state_dict().items()}
    rng = np.random.default_rng(seed)
    blobs = {}
    for blob, name in msra_names(depth).items():
        fan_in = int(np.prod(shapes[name][1:])) if len(shapes[name]) > 1 else 1
        if blob.endswith("_bn_s"):
            blobs[blob] = rng.uniform(0.2, 0.6, shapes[name]).astype(np.float32)
        elif blob.endswith(("_bn_b", "_b")):
            blobs[blob] = rng.normal(0, 0.05, shapes[name]).astype(np.float32)
        else:
            blobs[blob] = (rng.normal(0, 1, shapes[name]) * (2 / fan_in) ** 0.5).astype(np.float32)
        blobs[blob + "_momentum"] = np.zeros_like(blobs[blob])  # Detectron's .pkl files carry these
    return blobs


def _reference_msra_res4(blobs: dict, depth: int, bgr: torch.Tensor) -> torch.Tensor:
    """detectron2's ResNet on Caffe2 blobs: stride in each stage's first 1x1 conv, BN as an affine map."""
    def conv_affine(x, prefix, stride=1, padding=0, relu=True):
        w = torch.from_numpy(blobs[f"{prefix}_w"])
        x = F.conv2d(x, w, stride=stride, padding=padding)
        x = x * torch.from_numpy(blobs[f"{prefix}_bn_s"])[:, None, None] + torch.from_numpy(
            blobs[f"{prefix}_bn_b"])[:, None, None]
        return F.relu(x) if relu else x

    w = torch.from_numpy(blobs["conv1_w"])
    x = F.conv2d(bgr, w, stride=2, padding=3)
    x = F.relu(x * torch.from_numpy(blobs["res_conv1_bn_s"])[:, None, None]
               + torch.from_numpy(blobs["res_conv1_bn_b"])[:, None, None])
    x = F.max_pool2d(x, 3, 2, 1)
    for stage, blocks in zip((2, 3, 4), rel.BLOCKS[depth][:3]):
        for b in range(blocks):
            p = f"res{stage}_{b}"
            stride = 2 if b == 0 and stage > 2 else 1
            short = conv_affine(x, f"{p}_branch1", stride, relu=False) if b == 0 else x
            y = conv_affine(x, f"{p}_branch2a", stride)
            y = conv_affine(y, f"{p}_branch2b", 1, 1)
            y = conv_affine(y, f"{p}_branch2c", relu=False)
            x = F.relu(y + short)
    return x


@pytest.mark.slow
def test_msra_backbone_computes_what_detectron2_computes(tmp_path, capsys):
    depth = 50
    blobs = _msra_blobs(depth)
    (tmp_path / "R-50.pkl").write_bytes(pickle.dumps(blobs, protocol=2))
    out = tmp_path / "r50_msra.safetensors"
    assert main(["convert", "msra", str(tmp_path / "R-50.pkl"), "--out", str(out)]) == 0
    assert f"mapped {len(msra_names(depth))} of {len(msra_names(depth))} blobs" in capsys.readouterr().out
    overrides = __import__("json").loads(out.with_suffix(".json").read_text())["config_overrides"]
    assert overrides["model.backbone.stride_in_1x1"] and overrides["model.backbone.pixel_order"] == "bgr"
    cfg = load_config("airdet_r50", [f"{k}={v}".replace(" ", "").replace("True", "true")
                                     for k, v in overrides.items()])
    model = build_model(cfg.model, seed=0).eval()
    rgb = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(6))
    with torch.no_grad():
        got = model.backbone(model.transform.normalize(rgb))["res4"]
        bgr255 = rgb.flip(1) * 255 - torch.tensor([103.530, 116.280, 123.675])[:, None, None]
        want = _reference_msra_res4(blobs, depth, bgr255)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-3 * float(want.abs().max()))
    # without the stride switch the features differ: the switch is what makes them the release's
    plain = ResNetC4("resnet50_c4", str(out), 1)
    with torch.no_grad():
        other = plain(model.transform.normalize(rgb))["res4"]
    assert not torch.allclose(other, want, rtol=1e-2, atol=1e-2)


def test_msra_conversion_refuses_missing_and_reshaped_blobs(tmp_path):
    blobs = _msra_blobs(50)
    del blobs["res3_1_branch2b_w"]
    blobs["res4_0_branch1_w"] = blobs["res4_0_branch1_w"][:10]
    (tmp_path / "bad.pkl").write_bytes(pickle.dumps(blobs, protocol=2))
    with pytest.raises(ConversionError, match=r"missing blobs, first: res3_1_branch2b_w.*res4_0_branch1_w \(10,"):
        convert_msra(tmp_path / "bad.pkl", tmp_path / "x.safetensors")
    assert load_array_pickle(tmp_path / "bad.pkl")["conv1_w"].shape == (64, 3, 7, 7)


def test_release_switches_reach_the_modules_and_bad_values_are_named():
    from airdet.config import ConfigError
    from airdet.model.transform import ImageTransform
    from tests.conftest import TINY

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        m = build_model(load_config("airdet_lite0", TINY + ["model.release_numerics=true"]).model, seed=0)
        plain = build_model(load_config("airdet_lite0", TINY).model, seed=0)
    assert m.fusion.downsample == "bicubic" and plain.fusion.downsample == "area"
    assert m.roi_heads.classifier.local_reduce == "sum" and m.aggregator.logit_relu and not plain.aggregator.logit_relu
    assert not torch.equal(m.rpn.base_anchors, m.rpn.base_anchors.round())
    assert torch.equal(plain.rpn.base_anchors, plain.rpn.base_anchors.round())
    t = ImageTransform((0.1, 0.2, 0.3), (0.5, 0.5, 0.5), (8,), 8, 8, channel_order="bgr")
    x = torch.rand(3, 4, 4)
    torch.testing.assert_close(t.normalize(x), (x.flip(0) - torch.tensor([0.1, 0.2, 0.3])[:, None, None]) / 0.5)
    with pytest.raises(ValueError, match="stride_in_1x1 applies to the ResNets"):
        build_model(load_config("airdet_lite0", TINY + ["model.backbone.stride_in_1x1=true"]).model)
    with pytest.raises(ValueError, match="pixel_mean needs 3 values"):
        build_model(load_config("airdet_lite0", TINY + ["model.backbone.pixel_mean=[0.5,0.5]"]).model)
    with pytest.raises(ConfigError, match="pixel_order"):
        load_config("airdet_lite0", ["model.backbone.pixel_order=rbg"])
