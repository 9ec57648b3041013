"""The network's layer sizes and parameter names, without torch.

The torch module (`sfcn_core.model.SFCN`, training) and the numpy forward pass (`sfcn_core.forward`,
inference) are built from the same description: `stage_channels` gives the widths, `check` refuses an
architecture either would fail on, and `parameter_shapes` names every tensor a model file of that
architecture holds (the state dict of `SFCN`, "members.k." before each name for an ensemble).
"""
from __future__ import annotations

N_STAGES = 5
POOL = 4
BASE_CHANNELS = (64, 128, 256, 512, 1024)
BASE_FULL = 1024
BASE_LAST_UP = 32
HEAD_STAGES = 2  # transposed convolutions a category head replaces (the last ones), besides the output layer


def stage_channels(width: float) -> dict[str, object]:
    """Channel widths for a width multiplier: {"down": [5], "full": int, "up": [5]}."""
    if not (width > 0):
        raise ValueError(f"width must be positive, got {width}")

    def w(c):
        return max(1, int(round(c * width)))

    down = [w(c) for c in BASE_CHANNELS]
    # up_k halves the channel count of the stage it lands on, as figure 14 ([up1,pool4] = 512 + 512)
    up = [down[3], down[2], down[1], down[0], w(BASE_LAST_UP)]
    return {"down": down, "full": w(BASE_FULL), "up": up}


def up_inputs(channels: dict) -> list[int]:
    """The input width of each transposed convolution: full2's, then [up_{k-1}, pool_{5-k+1}]."""
    down, up = channels["down"], channels["up"]
    return [channels["full"], up[0] + down[3], up[1] + down[2], up[2] + down[1], up[3] + down[0]]


def check(in_channels: int, n_labels: int, n_neighbours: int, width: float, head_categories=(),
          shared_labels: int | None = None, head_labels: dict | None = None) -> tuple[int, dict]:
    """Raise ValueError for an architecture no network can have; return (shared_labels, head_labels) as
    the network holds them (shared_labels None -> n_labels; head_labels {str: [int]})."""
    if in_channels < 1 or n_labels < 1 or n_neighbours < 1:
        raise ValueError(
            f"in_channels, n_labels and n_neighbours must be >= 1, got {in_channels}, {n_labels}, {n_neighbours}")
    stage_channels(width)
    shared = int(n_labels) if shared_labels is None else int(shared_labels)
    if not 1 <= shared <= n_labels:
        raise ValueError(f"shared_labels must be in 1..{n_labels}, got {shared_labels}")
    heads = [str(c) for c in head_categories]
    if len(set(heads)) != len(heads):
        raise ValueError(f"head_categories has duplicates: {heads}")
    own_labels = {str(c): [int(i) for i in ids] for c, ids in (head_labels or {}).items()}
    own = [i for ids in own_labels.values() for i in ids]
    if (any(c not in heads for c in own_labels) or len(set(own)) != len(own)
            or not all(shared <= i < n_labels for i in own) or not all(own_labels.values())):
        raise ValueError(f"head_labels must give heads of head_categories distinct label ids in "
                         f"{shared}..{n_labels - 1}, got {own_labels}")
    return shared, own_labels


def parameter_shapes(arch: dict, widths: list) -> dict[str, tuple[int, ...]]:
    """{tensor name: shape} of a model file's tensors: ``arch`` its metadata's architecture, ``widths``
    one per member (a single network: one, names without the "members.k." prefix). Raises ValueError for
    an architecture `check` refuses."""
    heads = list(arch.get("head_categories") or [])
    shared, own_labels = check(arch["in_channels"], arch["n_labels"], arch["n_neighbours"], arch["width"], heads,
                               arch.get("shared_labels"), arch.get("head_labels"))
    n = int(arch["n_neighbours"])
    shapes: dict[str, tuple[int, ...]] = {}
    for k, width in enumerate(widths):
        prefix = f"members.{k}." if len(widths) > 1 else ""
        ch = stage_channels(width)
        down, up, up_in = ch["down"], ch["up"], up_inputs(ch)

        def linear(name, c_in, c_out, prefix=prefix):
            shapes[f"{prefix}{name}.weight"] = (c_out, c_in)
            shapes[f"{prefix}{name}.bias"] = (c_out,)

        for s, (c_in, c_out) in enumerate(zip([int(arch["in_channels"])] + down[:-1], down)):
            linear(f"down.{s}.conv", (n + 1) * c_in, c_out)
        linear("full1", down[4], ch["full"])
        linear("full2", ch["full"], ch["full"])
        for j, (c_in, c_out) in enumerate(zip(up_in, up)):
            linear(f"up.{j}.deconv", c_in, POOL * c_out)
        linear("out", up[4], shared)
        for i, category in enumerate(heads):
            for j, (c_in, c_out) in enumerate(zip(up_in[-HEAD_STAGES:], up[-HEAD_STAGES:])):
                linear(f"heads.{i}.up.{j}.deconv", c_in, POOL * c_out)
            linear(f"heads.{i}.out", up[4], len(own_labels.get(category, ())) or shared)
        shapes[f"{prefix}input_mean"] = (int(arch["in_channels"]),)
        shapes[f"{prefix}input_std"] = (int(arch["in_channels"]),)
    return shapes
