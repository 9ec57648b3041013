"""The SFCN module: shapes at every stage, the generating layer's order, fake nodes that never leak."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from sfcn_core.model import SFCN, GeneratingConv, mesh_logits, pyramid_tensors, stage_channels
from sfcn_core.pyramid import build_pyramid
from sfcn_core.read_mesh import load_mesh
from sfcn_core.resources import resource_path
from sfcn_core.train_loop import masked_loss

SAMPLES = ("octopus_125.off", "glasses_52.off", "human_9.off")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_pyramid(h: int, n: int, n_real: int, seed: int = 0):
    """Neighbour lists with -1 padding (all -1 for fake rows) and a real mask with fakes at the end of
    each group of 4, as the balanced tree puts them."""
    rng = np.random.default_rng(seed)
    real = np.ones(h, dtype=bool)
    fake = rng.choice(h, size=h - n_real, replace=False)
    real[fake] = False
    neighbours = []
    r = real.copy()
    for s in range(5):
        h_s = h // 4**s
        nb = rng.integers(0, h_s, size=(h_s, n))
        nb[rng.random((h_s, n)) < 0.2] = -1
        nb[~r] = -1
        neighbours.append(torch.as_tensor(nb))
        r = r.reshape(-1, 4).any(axis=1)
    return neighbours, torch.as_tensor(real)


@pytest.mark.parametrize("sample", SAMPLES)
def test_shapes_at_every_stage_on_real_pyramids(sample):
    mesh = load_mesh(resource_path("samples", sample))
    pyramid = build_pyramid(mesh)
    h = pyramid.h
    net = SFCN(in_channels=95, n_labels=5, n_neighbours=pyramid.n_neighbours, width=0.25).eval()
    ch = stage_channels(0.25)
    seen = {}

    def keep(name):
        return lambda module, inputs, output: seen.__setitem__(name, tuple(output.shape))

    for s, layer in enumerate(net.down):
        layer.register_forward_hook(keep(f"conv{s + 1}"))
    for k, layer in enumerate(net.up):
        layer.register_forward_hook(keep(f"up{k + 1}"))
    net.full1.register_forward_hook(keep("full1"))
    net.full2.register_forward_hook(keep("full2"))
    neighbours, real = pyramid_tensors(pyramid)
    x = torch.as_tensor(pyramid.permute(np.random.default_rng(0).random((mesh.n_faces, 95), dtype=np.float32)))
    out = net(x.unsqueeze(0), neighbours, real)
    # figure 14's table with the width multiplier
    for s in range(5):
        assert seen[f"conv{s + 1}"] == (1, h // 4**s, ch["down"][s])
    assert seen["full1"] == seen["full2"] == (1, h // 1024, ch["full"])
    for k in range(5):
        assert seen[f"up{k + 1}"] == (1, h // 4 ** (4 - k), ch["up"][k])
    assert out.shape == (1, h, 5)
    logits = mesh_logits(net, pyramid.unpermute(x.numpy()), pyramid)
    assert logits.shape == (mesh.n_faces, 5) and logits.dtype == np.float32
    np.testing.assert_allclose(logits, pyramid.unpermute(out[0].detach().numpy()), rtol=1e-4, atol=1e-5)


def test_channel_widths_follow_figure_14():
    ch = stage_channels(1.0)
    assert ch == {"down": [64, 128, 256, 512, 1024], "full": 1024, "up": [512, 256, 128, 64, 32]}
    net = SFCN(95, 8, 8)
    # [up1, pool4] = 512 + 512 ... [up4, pool1] = 64 + 64, as the table's concatenations
    assert [m.deconv.in_features for m in net.up] == [1024, 1024, 512, 256, 128]
    assert net.down[0].conv.in_features == 9 * 95


def test_batch_of_two_equals_two_singles():
    neighbours, real = random_pyramid(2048, 6, 1900, seed=3)
    net = SFCN(7, 3, 6, width=0.125, dropout=0.0).eval()
    x = torch.rand(2, 2048, 7)
    both = net(x, neighbours, real)
    for b in range(2):
        torch.testing.assert_close(both[b], net(x[b:b + 1], neighbours, real)[0], rtol=1e-5, atol=1e-6)


def test_sorting_orders_neighbours_by_summed_squared_difference():
    layer = GeneratingConv(in_channels=2, out_channels=1, n_neighbours=4)
    # node 0 at (0, 0); neighbours 1..3 at squared distances 9+1, 1, 4+4; node 4 is fake
    x = torch.tensor([[[0.0, 0.0], [3.0, 1.0], [1.0, 0.0], [2.0, -2.0], [0.0, 0.0]]])
    neighbours = torch.tensor([[1, -1, 2, 3], [0, 2, -1, -1], [0, 1, 4, -1], [0, 1, 2, -1], [-1, -1, -1, -1]])
    real = torch.tensor([True, True, True, True, False])
    rows = layer.generate(x, neighbours, real)[0]
    assert rows.shape == (5, 5, 2)
    # row 0: source first, then 2 (d=1), 3 (d=8), 1 (d=10), the padding last as a zero
    assert rows[0].tolist() == [[0, 0], [1, 0], [2, -2], [3, 1], [0, 0]]
    # row 2 (at (1,0)): neighbour 0 (d=1), 1 (d=5), then the fake node 4 counts as padding: zero, last
    assert rows[2].tolist() == [[1, 0], [0, 0], [3, 1], [0, 0], [0, 0]]
    layer.sort_neighbours = False
    rows = layer.generate(x, neighbours, real)[0]
    assert rows[0].tolist() == [[0, 0], [3, 1], [0, 0], [1, 0], [2, -2]]  # the pyramid's order
    # and the switch on the whole network reaches every layer
    net = SFCN(2, 2, 4, width=0.125)
    net.sort_neighbours = False
    assert not any(layer.sort_neighbours for layer in net.down) and not net.architecture()["sort_neighbours"]


def test_sorting_changes_the_network_output():
    neighbours, real = random_pyramid(1024, 8, 1000, seed=1)
    torch.manual_seed(0)
    net = SFCN(5, 3, 8, width=0.125, dropout=0.0).eval()
    x = torch.rand(1, 1024, 5)
    with torch.no_grad():
        sorted_out = net(x, neighbours, real)
        net.sort_neighbours = False
        plain = net(x, neighbours, real)
    assert not torch.allclose(sorted_out, plain)
    # sorting makes the output independent of the order of each neighbour list
    shuffled = [nb[:, torch.randperm(nb.shape[1])] for nb in neighbours]
    net.sort_neighbours = True
    with torch.no_grad():
        torch.testing.assert_close(net(x, shuffled, real), sorted_out)


def test_fake_nodes_never_reach_real_outputs():
    neighbours, real = random_pyramid(4096, 8, 3300, seed=2)
    # some real rows point at fake nodes too: they must count as padding
    nb0 = neighbours[0].clone()
    fake_idx = torch.nonzero(~real).flatten()
    nb0[real.nonzero().flatten()[:500], 0] = fake_idx[:500]
    neighbours[0] = nb0
    torch.manual_seed(0)
    net = SFCN(95, 4, 8, width=0.25, dropout=0.0).eval()
    net.set_standardisation(np.full(95, 0.3), np.full(95, 0.1))  # a fake's zero input is not zero after it
    x = torch.rand(1, 4096, 95)
    x[:, ~real] = 0
    with torch.no_grad():
        out = net(x, neighbours, real)
        noisy = x.clone()
        noisy[:, ~real] = torch.randn(int((~real).sum()), 95) * 100
        out_noisy = net(noisy, neighbours, real)
    assert torch.equal(out[:, real], out_noisy[:, real])


def test_fake_and_unlabelled_nodes_add_nothing_to_the_loss():
    torch.manual_seed(0)
    logits = torch.randn(64, 5, requires_grad=True)
    targets = torch.randint(0, 5, (64,))
    targets[::3] = -1  # fakes and unlabelled faces
    weights = torch.rand(64)
    loss = masked_loss(logits, targets, weights)
    perturbed = logits.detach().clone()
    perturbed[targets < 0] += torch.randn(int((targets < 0).sum()), 5) * 50
    weights2 = weights.clone()
    weights2[targets < 0] = 1e6
    assert torch.equal(loss, masked_loss(perturbed, targets, weights2))
    loss.backward()
    assert torch.all(logits.grad[targets < 0] == 0)
    assert torch.any(logits.grad[targets >= 0] != 0)
    # and the value is the weighted mean cross-entropy of the rest
    keep = targets >= 0
    ce = torch.nn.functional.cross_entropy(logits[keep], targets[keep], reduction="none")
    torch.testing.assert_close(loss, (ce * weights[keep]).sum() / weights[keep].sum())


def test_wrong_shapes_raise_value_error_naming_the_expected_shape():
    neighbours, real = random_pyramid(1024, 8, 1000)
    net = SFCN(95, 4, 8, width=0.125)
    with pytest.raises(ValueError, match=r"\(B, h, 95\)"):
        net(torch.rand(1, 1024, 94), neighbours, real)
    with pytest.raises(ValueError, match="multiple of 1024"):
        net(torch.rand(1, 1000, 95), [nb[:1000] for nb in neighbours], real[:1000])
    with pytest.raises(ValueError, match=r"neighbours\[2\] must be a \(64, 8\)"):
        bad = list(neighbours)
        bad[2] = bad[2][:, :7]
        net(torch.rand(1, 1024, 95), bad, real)
    with pytest.raises(ValueError, match="list of 5"):
        net(torch.rand(1, 1024, 95), neighbours[:4], real)


def test_category_heads_start_as_the_shared_layers_and_act_only_for_their_category():
    neighbours, real = random_pyramid(1024, 8, 900, seed=3)
    torch.manual_seed(0)
    net = SFCN(95, 6, 8, width=0.25, dropout=0.0).eval()
    x = torch.rand(1, 1024, 95)
    with torch.no_grad():
        shared = net(x, neighbours, real)
        tuned = net.with_heads(["Cup", "Vase"]).eval()
        assert tuned.head_categories == ["Cup", "Vase"] and tuned.architecture()["head_categories"] == ["Cup", "Vase"]
        for category in (None, "Cup", "Vase", "Chair"):  # a fresh head is a copy; Chair has none
            assert torch.equal(tuned(x, neighbours, real, category), shared)
        tuned.head("Cup").up[0].deconv.bias.add_(0.5)
        tuned.head("Cup").out.weight.mul_(2)
        cup = tuned(x, neighbours, real, "Cup")
        assert not torch.allclose(cup, shared)
        for category in (None, "Vase", "Chair"):
            assert torch.equal(tuned(x, neighbours, real, category), shared)
        assert torch.equal(net(x, neighbours, real), shared)  # with_heads copied, the original is untouched
        # fake nodes reach no real output through a head either
        noisy = x.clone()
        noisy[:, ~real] = torch.randn(int((~real).sum()), 95) * 100
        assert torch.equal(tuned(noisy, neighbours, real, "Cup")[:, real], cup[:, real])
    # mesh_logits hands the category on
    mesh = load_mesh(resource_path("samples", "octopus_125.off"))
    pyramid = build_pyramid(mesh)
    features = np.random.default_rng(0).random((mesh.n_faces, 95), dtype=np.float32)
    cup = mesh_logits(tuned, features, pyramid, category="Cup")
    assert cup.shape == (mesh.n_faces, 6) and not np.allclose(cup, mesh_logits(tuned, features, pyramid))
    np.testing.assert_array_equal(mesh_logits(tuned, features, pyramid, category="Vase"),
                                  mesh_logits(net, features, pyramid))
    with pytest.raises(ValueError, match="duplicates"):
        SFCN(95, 6, 8, width=0.25, head_categories=["Cup", "Cup"])
