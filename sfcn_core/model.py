"""The Shape Fully Convolutional Network (thesis section 3.3, figure 14) as a torch module.

Data layout: channel-last, ``x (B, h, C)`` in the pyramid's permuted node order, where ``h`` is divisible by
``4**5`` so five max-poolings of 4 consecutive nodes are exact. Stage ``s`` (0..4) works on ``h / 4**s`` nodes
whose neighbour lists ``neighbours[s] (h / 4**s, n)`` come from `sfcn_core.pyramid` (-1 = padding).

Down path, per stage (section 3.3.2-3.3.4):
  generating layer: gather the n neighbours of every node (padding gathers a zero row), order them by the
  summed squared feature difference to the source node on this layer's input (one argsort of an (h_s, n)
  key; padding sorts last; ties keep the pyramid's order), concatenate [source, sorted neighbours] into
  (B, h_s, n+1, C);
  convolution with kernel (1, n+1): the same as one Linear over the (n+1)*C values of each row;
  ReLU, then max-pool 4 consecutive nodes.
Bottom: two 1x1 layers of 1024*width with 40% dropout between.
Up path: five transposed convolutions (4, 1) stride 4 (a Linear from C_in to 4*C_out, each coarse node
writing its 4 children), each followed by ReLU and, for the first four, concatenated with the output of the
matching pooling stage ([up, pool], figure 14's table); a 1x1 output layer gives the logits.

Fake nodes (the pyramid's padding, ``perm == -1``) never reach a real node: after every down-path
convolution their activations are set to zero, and a neighbour index that points at a fake node is treated as
padding (gathers zero, sorts last). Since activations are non-negative after ReLU, a zero never wins a
max-pool over real nodes, and the up path never mixes nodes; so real outputs do not depend on fake inputs.

Input standardisation (per-channel mean and std of the training set) is part of the module, as buffers
``input_mean`` / ``input_std``, so callers feed the raw features.

Category heads (optional, `sfcn finetune`): a joint model over several categories may carry, per category, its
own copy of the last ``HEAD_STAGES`` transposed convolutions and of the output layer, trained on that
category's shapes alone with the rest of the network frozen. ``forward(..., category=c)`` runs c's head where
there is one, and the shared layers otherwise; the shared layers stay what they were, so a model with heads
gives the joint model's logits when no category is named.

A category the network was never trained on (new label names) gets a head with an output layer of its own
size (``head_labels``: {category: its label ids}, ids ``shared_labels``..``n_labels``-1 of the label space,
which the shared output layer does not give). The output is always (B, h, n_labels) over the whole label
space: a head fills its category's columns, the shared output layer the first ``shared_labels``; the other
columns are zero and mean nothing, as every caller restricts the logits to one category's labels.

`SFCNEnsemble` holds several SFCNs (the same inputs and labels; widths may differ) trained on the same
shapes from other seeds and averages their logits (after the caller's restriction to a category's labels
and softmax, a renormalised product of the members' distributions); it is used wherever an SFCN is.

This module is the network for training and fine-tuning; inference runs the same computation in numpy
(`sfcn_core.forward`, no torch), both built from `sfcn_core.architecture`.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .architecture import HEAD_STAGES, N_STAGES, POOL, check, stage_channels, up_inputs


class GeneratingConv(nn.Module):
    """Generating layer + convolution with kernel (1, n+1) + ReLU of one down-path stage.

    forward(x (B, h_s, C_in), neighbours (h_s, n) long, real (h_s,) bool) -> (B, h_s, C_out)."""

    def __init__(self, in_channels: int, out_channels: int, n_neighbours: int, sort_neighbours: bool = True):
        super().__init__()
        self.in_channels = in_channels
        self.n_neighbours = n_neighbours
        self.sort_neighbours = sort_neighbours
        self.conv = nn.Linear((n_neighbours + 1) * in_channels, out_channels)

    def _neighbour_index(self, x: torch.Tensor, neighbours: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """Rows of the zero-padded, batch-flattened input to gather: (B, h_s, n), in convolution order."""
        b, h, c = x.shape
        # a neighbour that is padding or a fake node points at the appended zero row (index h)
        valid = neighbours >= 0
        valid &= real[neighbours.clamp(min=0)]
        index = torch.where(valid, neighbours, torch.full_like(neighbours, h))  # (h, n)
        offsets = (torch.arange(b, device=x.device) * (h + 1)).view(b, 1, 1)
        flat_index = index.unsqueeze(0) + offsets  # (B, h, n)
        if not self.sort_neighbours:
            return flat_index
        with torch.no_grad():
            # |x_j - x_i|^2 = |x_j|^2 - 2 x_i.x_j + |x_i|^2; the last term is the same along a row, so the
            # order only needs the first two: one gather and one batched dot product, no (h, n, C) difference
            xd = x.detach()
            sq = torch.cat([xd.square().sum(dim=2), xd.new_zeros(b, 1)], dim=1).reshape(-1)  # (B (h+1),)
            padded = torch.cat([xd, xd.new_zeros(b, 1, c)], dim=1).reshape(b * (h + 1), c)
            gathered = padded.index_select(0, flat_index.reshape(-1)).view(b * h, self.n_neighbours, c)
            dots = torch.bmm(gathered, xd.reshape(b * h, c, 1)).view(b, h, self.n_neighbours)
            key = sq[flat_index] - 2.0 * dots
            key.masked_fill_(~valid.unsqueeze(0), float("inf"))
            order = key.argsort(dim=2, stable=True)
            return flat_index.gather(2, order)

    def generate(self, x: torch.Tensor, neighbours: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """The generating layer alone: (B, h_s, C) -> (B, h_s, n+1, C), [source, neighbours in convolution
        order]."""
        b, h, c = x.shape
        flat_index = self._neighbour_index(x, neighbours, real)
        padded = torch.cat([x, x.new_zeros(b, 1, c)], dim=1).reshape(b * (h + 1), c)
        neighbours_x = padded.index_select(0, flat_index.reshape(-1)).view(b, h, self.n_neighbours, c)
        return torch.cat([x.unsqueeze(2), neighbours_x], dim=2)

    def forward(self, x: torch.Tensor, neighbours: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        b, h, c = x.shape
        flat_index = self._neighbour_index(x, neighbours, real)
        padded = torch.cat([x, x.new_zeros(b, 1, c)], dim=1).reshape(b * (h + 1), c)
        neighbours_x = padded.index_select(0, flat_index.reshape(-1)).view(b, h, self.n_neighbours * c)
        # the (1, n+1) convolution of [source, neighbours] without materialising the concatenation
        weight = self.conv.weight
        y = torch.addmm(self.conv.bias, x.reshape(b * h, c), weight[:, :c].t())
        y = y.addmm_(neighbours_x.reshape(b * h, -1), weight[:, c:].t()).view(b, h, -1)
        y = torch.relu(y)
        # fake nodes carry exactly zero, so they never win a max-pool nor feed a neighbour
        return y * real.view(1, h, 1).to(y.dtype)


class UpConv(nn.Module):
    """Transposed convolution (4, 1) stride 4 + ReLU: (B, h_s, C_in) -> (B, 4 h_s, C_out)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.out_channels = out_channels
        self.deconv = nn.Linear(in_channels, POOL * out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, h, _ = x.shape
        return torch.relu(self.deconv(x)).reshape(b, h * POOL, self.out_channels)


class CategoryHead(nn.Module):
    """One category's copy of the last `HEAD_STAGES` up-path layers (``up``) and of the output layer
    (``out``)."""

    def __init__(self, up_in: list[int], up_out: list[int], n_labels: int):
        super().__init__()
        self.up = nn.ModuleList(UpConv(c_in, c_out) for c_in, c_out in zip(up_in, up_out))
        self.out = nn.Linear(up_out[-1], n_labels)


class SFCN(nn.Module):
    """SFCN(in_channels, n_labels, n_neighbours, width=1.0, sort_neighbours=True, dropout=0.4,
    head_categories=(), shared_labels=None, head_labels=None).

    forward(x (B, h, in_channels), neighbours [5 x (h / 4**s, n) long], real (h,) bool | None, category=None)
        -> logits (B, h, n_labels). ``real`` marks the real nodes (``pyramid.perm >= 0``); None = all real.
    ``category``: run that category's head if ``head_categories`` has it (else the shared layers).
    ``shared_labels``: the labels the shared output layer gives (0..shared_labels-1; None: all n_labels);
    ``head_labels``: {category: [label ids]} of the heads whose output layer is their own (new labels)."""

    def __init__(
        self,
        in_channels: int,
        n_labels: int,
        n_neighbours: int,
        width: float = 1.0,
        sort_neighbours: bool = True,
        dropout: float = 0.4,
        head_categories=(),
        shared_labels: int | None = None,
        head_labels: dict | None = None,
    ):
        super().__init__()
        shared, own_labels = check(in_channels, n_labels, n_neighbours, width, head_categories,
                                   shared_labels, head_labels)
        ch = stage_channels(width)
        self.in_channels = int(in_channels)
        self.n_labels = int(n_labels)
        self.n_neighbours = int(n_neighbours)
        self.width = float(width)
        self.dropout_p = float(dropout)
        self.channels = ch
        down = ch["down"]
        self.down = nn.ModuleList(
            GeneratingConv(c_in, c_out, n_neighbours, sort_neighbours)
            for c_in, c_out in zip([in_channels] + down[:-1], down)
        )
        self.full1 = nn.Linear(down[4], ch["full"])
        self.dropout = nn.Dropout(dropout)
        self.full2 = nn.Linear(ch["full"], ch["full"])
        up = ch["up"]
        up_in = up_inputs(ch)
        self.up = nn.ModuleList(UpConv(c_in, c_out) for c_in, c_out in zip(up_in, up))
        self.shared_labels = shared
        self.out = nn.Linear(up[4], self.shared_labels)
        self.head_categories = [str(c) for c in head_categories]
        self.head_labels = own_labels
        self.heads = nn.ModuleList(CategoryHead(up_in[-HEAD_STAGES:], up[-HEAD_STAGES:],
                                                len(self.head_labels.get(c, ())) or self.shared_labels)
                                   for c in self.head_categories)
        self.register_buffer("input_mean", torch.zeros(in_channels))
        self.register_buffer("input_std", torch.ones(in_channels))

    @property
    def sort_neighbours(self) -> bool:
        return self.down[0].sort_neighbours

    @sort_neighbours.setter
    def sort_neighbours(self, value: bool) -> None:
        for layer in self.down:
            layer.sort_neighbours = bool(value)

    def architecture(self) -> dict:
        """The constructor arguments, for model metadata: SFCN(**net.architecture()) rebuilds it."""
        return {
            "in_channels": self.in_channels,
            "n_labels": self.n_labels,
            "n_neighbours": self.n_neighbours,
            "width": self.width,
            "sort_neighbours": self.sort_neighbours,
            "dropout": self.dropout_p,
            **({"head_categories": list(self.head_categories)} if self.head_categories else {}),
            **({"shared_labels": self.shared_labels} if self.shared_labels != self.n_labels else {}),
            **({"head_labels": {c: list(ids) for c, ids in self.head_labels.items()}} if self.head_labels else {}),
        }

    def with_heads(self, categories, new_labels: dict | None = None) -> SFCN:
        """A copy of this network with a head for each of ``categories``, each starting as a copy of the
        shared layers it replaces (so its logits start equal to the shared ones); existing heads are kept.

        ``new_labels``: {category: [label ids]} for those of ``categories`` with labels of their own, ids
        from ``n_labels`` on (the label space grows to cover them): their output layer is new, of their
        size, zero (every label equally likely until trained)."""
        new_labels = {str(c): [int(i) for i in ids] for c, ids in (new_labels or {}).items()}
        names = self.head_categories + [str(c) for c in categories if str(c) not in self.head_categories]
        if any(c not in names[len(self.head_categories):] for c in new_labels):
            raise ValueError(f"new_labels names categories that are not new heads: {sorted(new_labels)}")
        own = [i for ids in new_labels.values() for i in ids]
        if own and min(own) < self.n_labels:
            raise ValueError(f"new label ids must start at n_labels {self.n_labels}, got {sorted(own)[:4]}")
        net = SFCN(self.in_channels, max([self.n_labels, *(i + 1 for i in own)]), self.n_neighbours, self.width,
                   self.sort_neighbours, self.dropout_p, names, self.shared_labels,
                   {**self.head_labels, **new_labels})
        state = net.state_dict()
        state.update(self.state_dict())  # shared layers and the existing heads (load_state_dict copies them)
        net.load_state_dict(state)
        for k in range(len(self.head_categories), len(names)):
            head = net.heads[k]
            for j, layer in enumerate(head.up):
                layer.load_state_dict(self.up[N_STAGES - HEAD_STAGES + j].state_dict())
            if names[k] in new_labels:
                nn.init.zeros_(head.out.weight)
                nn.init.zeros_(head.out.bias)
            else:
                head.out.load_state_dict(self.out.state_dict())
        return net

    def head(self, category: str | None) -> CategoryHead | None:
        """The head of ``category``, or None where it has none."""
        if category is None or category not in self.head_categories:
            return None
        return self.heads[self.head_categories.index(category)]

    def set_standardisation(self, mean, std) -> None:
        """Per-channel input mean (C,) and std (C,); a std of 0 becomes 1 (a constant channel)."""
        mean = torch.as_tensor(np.asarray(mean, dtype=np.float32))
        std = torch.as_tensor(np.asarray(std, dtype=np.float32))
        if mean.shape != (self.in_channels,) or std.shape != (self.in_channels,):
            raise ValueError(f"mean and std must be ({self.in_channels},), "
                             f"got {tuple(mean.shape)} and {tuple(std.shape)}")
        std = torch.where(std > 1e-8, std, torch.ones_like(std))
        self.input_mean.copy_(mean)
        self.input_std.copy_(std)

    def check_inputs(self, x: torch.Tensor, neighbours, real) -> torch.Tensor:
        if x.dim() != 3 or x.shape[2] != self.in_channels:
            raise ValueError(f"x must be (B, h, {self.in_channels}), got {tuple(x.shape)}")
        h = x.shape[1]
        if h == 0 or h % POOL**N_STAGES:
            raise ValueError(f"h must be a positive multiple of {POOL**N_STAGES}, got {h}")
        if len(neighbours) != N_STAGES:
            raise ValueError(f"neighbours must be a list of {N_STAGES} arrays, got {len(neighbours)}")
        for s, nb in enumerate(neighbours):
            expected = (h // POOL**s, self.n_neighbours)
            if tuple(nb.shape) != expected or nb.dtype != torch.long:
                raise ValueError(f"neighbours[{s}] must be a {expected} LongTensor, got {tuple(nb.shape)} {nb.dtype}")
        if real is None:
            return torch.ones(h, dtype=torch.bool, device=x.device)
        if tuple(real.shape) != (h,):
            raise ValueError(f"real must be ({h},) bool, got {tuple(real.shape)}")
        return real.to(torch.bool)

    def forward(self, x: torch.Tensor, neighbours, real: torch.Tensor | None = None,
                category: str | None = None) -> torch.Tensor:
        return self.head_logits(*self.trunk(x, neighbours, real), category)

    def trunk(self, x: torch.Tensor, neighbours, real: torch.Tensor | None = None):
        """What every head reads, the same for all categories: (y (B, h / 4**(HEAD_STAGES), C), skips), y the
        input of the first up-path layer a head replaces, skips [HEAD_STAGES - 1] the pooling outputs
        (finest first) concatenated after the head's layers but the last. forward = head_logits(*trunk(...))."""
        real = self.check_inputs(x, neighbours, real)
        x = (x - self.input_mean) / self.input_std
        x = x * real.view(1, -1, 1).to(x.dtype)  # fake nodes enter as zero
        pools = []
        for s, layer in enumerate(self.down):
            y = layer(x, neighbours[s], real)
            b, h, c = y.shape
            x = y.view(b, h // POOL, POOL, c).amax(dim=2)
            real = real.view(-1, POOL).any(dim=1)
            pools.append(x)
        y = torch.relu(self.full1(x))
        y = self.dropout(y)
        y = torch.relu(self.full2(y))
        for k, layer in enumerate(self.up[:N_STAGES - HEAD_STAGES]):
            y = torch.cat([layer(y), pools[N_STAGES - 2 - k]], dim=2)
        return y, pools[:HEAD_STAGES - 1]

    def head_logits(self, y: torch.Tensor, skips, category: str | None = None) -> torch.Tensor:
        """The logits (B, h, n_labels) from `trunk`'s output: ``category``'s head where it has one, else the
        shared layers."""
        up, out = list(self.up[N_STAGES - HEAD_STAGES:]), self.out
        head = self.head(category)
        if head is not None:
            up, out = list(head.up), head.out
        for k, layer in enumerate(up):
            y = layer(y)
            if k < HEAD_STAGES - 1:
                y = torch.cat([y, skips[HEAD_STAGES - 2 - k]], dim=2)
        logits = out(y)
        if logits.shape[2] == self.n_labels:
            return logits
        own = self.head_labels.get(category) if head is not None else None
        columns = torch.as_tensor(own if own is not None else range(self.shared_labels), device=logits.device)
        return logits.new_zeros(*logits.shape[:2], self.n_labels).index_copy(2, columns, logits)


class SFCNEnsemble(nn.Module):
    """SFCNEnsemble([SFCN, ...]): members of one architecture apart from their widths; forward as
    `SFCN.forward`, giving the mean of the members' logits (B, h, n_labels). Inference only: members run in
    eval mode like one network."""

    def __init__(self, members: list[SFCN]):
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        first = {k: v for k, v in members[0].architecture().items() if k != "width"}
        for m in members[1:]:
            other = {key: v for key, v in m.architecture().items() if key != "width"}
            if other != first:
                raise ValueError(f"architecture {m.architecture()} differs from member 0's {members[0].architecture()} "
                                 "(only the width may)")
        self.members = nn.ModuleList(members)

    def __getattr__(self, name):
        # the members' common attributes (in_channels, n_labels, width, input_mean, ...) are the ensemble's
        if name in ("in_channels", "n_labels", "n_neighbours", "width", "dropout_p", "channels", "sort_neighbours",
                    "input_mean", "input_std", "head_categories", "shared_labels", "head_labels"):
            return getattr(self.members[0], name)
        return super().__getattr__(name)

    def architecture(self) -> dict:
        """Member 0's constructor arguments plus ``members`` (their number) and ``member_widths``."""
        return {**self.members[0].architecture(), "members": len(self.members),
                "member_widths": [m.width for m in self.members]}

    def forward(self, x: torch.Tensor, neighbours, real: torch.Tensor | None = None,
                category: str | None = None) -> torch.Tensor:
        return torch.stack([m(x, neighbours, real, category) for m in self.members]).mean(dim=0)


def pyramid_tensors(pyramid, device=None) -> tuple[list[torch.Tensor], torch.Tensor]:
    """A `sfcn_core.pyramid.Pyramid`'s neighbour lists as LongTensors and its real-node mask (h,) bool."""
    neighbours = [torch.as_tensor(np.asarray(nb, dtype=np.int64), device=device) for nb in pyramid.neighbours]
    real = torch.as_tensor(np.asarray(pyramid.perm) >= 0, device=device)
    return neighbours, real


def mesh_logits(net: SFCN | SFCNEnsemble, features: np.ndarray, pyramid, device=None,
                category: str | None = None) -> np.ndarray:
    """Network logits for one prepared mesh: features (F, C) of the mesh the pyramid was built on ->
    (F, L) float32, in the mesh's face order (eval mode, no gradient); ``category``: its head, if any."""
    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[0] != pyramid.n_faces:
        raise ValueError(f"features must be ({pyramid.n_faces}, C), got {features.shape}")
    neighbours, real = pyramid_tensors(pyramid, device)
    x = torch.as_tensor(pyramid.permute(features), device=device).unsqueeze(0)
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad():
            logits = net(x, neighbours, real, category)[0].cpu().numpy()
    finally:
        net.train(was_training)
    return pyramid.unpermute(logits).astype(np.float32)
