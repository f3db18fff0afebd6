import torch
import torch.nn.functional as F

from airdet.model.relations import ChannelRelation, SpatialRelation, depthwise_correlate


def test_channel_relation_is_sum_of_joint_and_separate_terms():
    torch.manual_seed(0)
    rc = ChannelRelation(in_channels=6, out_channels=8).eval()
    for bn in (rc.joint[1], rc.separate[1]):  # non-trivial BN statistics
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.5, 2)
    a, b = torch.randn(2, 6, 5, 5), torch.randn(2, 6, 5, 5)

    def term(block, x, w, bn_slice):
        bn = block[1]
        y = F.conv2d(x, w)
        y = (y - bn.running_mean[bn_slice, None, None]) / torch.sqrt(bn.running_var[bn_slice, None, None] + bn.eps)
        return F.relu(y * bn.weight[bn_slice, None, None] + bn.bias[bn_slice, None, None])

    joint = term(rc.joint, torch.cat([a, b], 1), rc.joint[0].weight, slice(0, 8))
    w = rc.separate[0].weight  # [8, 6, 1, 1]: first 4 outputs see A, last 4 see B
    conv_a = term(rc.separate, a, w[:4], slice(0, 4))
    conv_b = term(rc.separate, b, w[4:], slice(4, 8))
    expected = joint + torch.cat([conv_a, conv_b], 1)  # Conv(Cat(A, B)) + Cat(Conv(A), Conv(B))
    torch.testing.assert_close(rc(a, b), expected)


def test_channel_relation_rejects_odd_width():
    try:
        ChannelRelation(4, 5)
    except ValueError as e:
        assert "even" in str(e)
    else:
        raise AssertionError("odd out_channels accepted")


def test_depthwise_correlation_scales_each_channel():
    q = torch.randn(3, 4, 6, 7)
    k = torch.randn(3, 4)
    out = depthwise_correlate(q, k)
    assert out.shape == q.shape
    torch.testing.assert_close(out[1, 2], q[1, 2] * k[1, 2])


def test_learned_spatial_relation_shapes():
    s = torch.randn(2, 8, 7, 7)
    rs = SpatialRelation(channels=8, spatial_size=7, hidden=5)
    assert rs.kernel(s).shape == (2, 8)
    q = torch.randn(2, 8, 7, 7)
    torch.testing.assert_close(rs(q, s), q * rs.kernel(s)[:, :, None, None])
