"""How a scalar quantity is coloured: its colormap and colour range, chosen per quantity name (no widgets).

A `Colouring` is what the user chose for one quantity: a colormap, how the range is found ("full": the
quantity's own range, `Quantity.colour_range`; "percentile": clamped to the [p, 100 - p] percentiles of its
finite values; "manual": low and high as typed) and whether a diverging map is centred at 0 (the range made
symmetric, -m..m). `colour_range(values, colouring, full)` turns it into the (low, high) the lookup table
maps. `ColouringStore` keeps one per quantity name in QSettings, so a channel keeps its colours across
meshes and runs. A signed field (finite values on both sides of 0) starts on a diverging map centred at 0.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

SEQUENTIAL = ("viridis", "plasma", "inferno", "magma", "cividis", "turbo", "gray")
DIVERGING = ("coolwarm", "RdBu_r", "seismic", "PiYG")
COLORMAPS = SEQUENTIAL + DIVERGING
MODES = ("full", "percentile", "manual")
HISTOGRAM_BINS = 64
SETTINGS_GROUP = "colours"


@dataclass(frozen=True)
class Colouring:
    """One quantity's colours. percentile: p of the [p, 100 - p] clamp, 0 <= p < 50. low/high: the manual
    range. centred: the range symmetric about 0 (for diverging maps of signed fields)."""

    cmap: str = "viridis"
    mode: str = "full"
    percentile: float = 2.0
    low: float = 0.0
    high: float = 1.0
    centred: bool = False

    def with_(self, **changes) -> Colouring:
        return replace(self, **changes)


def is_signed(values: np.ndarray) -> bool:
    """Finite values on both sides of 0 (a field that a diverging map centred at 0 reads best)."""
    finite = values[np.isfinite(values)]
    return bool(finite.size) and float(finite.min()) < 0.0 < float(finite.max())


def default_colouring(values: np.ndarray, cmap: str = "viridis") -> Colouring:
    """A signed field: the first diverging map, centred at 0; else ``cmap`` over the full range."""
    if is_signed(values):
        return Colouring(cmap=DIVERGING[0], centred=True)
    return Colouring(cmap=cmap if cmap in COLORMAPS else "viridis")


def percentile_range(values: np.ndarray, p: float) -> tuple[float, float]:
    """The (p, 100 - p) percentiles of the finite values (numpy's linear interpolation); (0, 1) if none."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return (0.0, 1.0)
    p = float(min(max(p, 0.0), 49.9))
    lo, hi = np.percentile(finite, [p, 100.0 - p])
    return float(lo), float(hi)


def colour_range(values: np.ndarray, colouring: Colouring, full: tuple[float, float]) -> tuple[float, float]:
    """(low, high) the lookup table maps for ``values`` (F,) under ``colouring``; ``full`` is the quantity's
    own range (`Quantity.colour_range`). Never empty: high > low."""
    if colouring.mode == "percentile":
        lo, hi = percentile_range(values, colouring.percentile)
    elif colouring.mode == "manual":
        lo, hi = float(colouring.low), float(colouring.high)
    else:
        lo, hi = float(full[0]), float(full[1])
    if colouring.centred:
        m = max(abs(lo), abs(hi))
        lo, hi = -m, m
    if not hi > lo:
        hi = lo + max(abs(lo) * 1e-6, 1e-9)
    return lo, hi


def histogram(values: np.ndarray, bins: int = HISTOGRAM_BINS) -> tuple[np.ndarray, np.ndarray]:
    """(counts (bins,), edges (bins + 1,)) of the finite values."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return np.zeros(bins, np.int64), np.linspace(0.0, 1.0, bins + 1)
    lo, hi = float(finite.min()), float(finite.max())
    if not hi > lo:
        hi = lo + 1e-9
    return np.histogram(finite, bins=bins, range=(lo, hi))


def colormap_table(cmap: str, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 colours of a matplotlib colormap (the 3D view's lookup table is built from the same)."""
    from matplotlib import colormaps

    return (colormaps[cmap](np.linspace(0.0, 1.0, n))[:, :3] * 255).round().astype(np.uint8)


class ColouringStore:
    """`Colouring` per quantity name, kept in a QSettings under ``colours/<name>/``."""

    def __init__(self, settings):
        self.settings = settings
        self._cache: dict[str, Colouring] = {}

    @staticmethod
    def _key(name: str) -> str:
        # QSettings treats '/' as a group separator and '[' ']' are awkward in INI keys
        return SETTINGS_GROUP + "/" + "".join(c if c.isalnum() or c in "_-" else "_" for c in name)

    def get(self, name: str, values: np.ndarray, cmap: str = "viridis") -> Colouring:
        """The stored colouring of ``name``, else the default for its ``values``."""
        if name in self._cache:
            return self._cache[name]
        base = default_colouring(values, cmap)
        s = self.settings
        key = self._key(name)
        if s.value(key + "/cmap") is None:
            return base
        try:
            stored = Colouring(
                cmap=str(s.value(key + "/cmap")), mode=str(s.value(key + "/mode", base.mode)),
                percentile=float(s.value(key + "/percentile", base.percentile)),
                low=float(s.value(key + "/low", base.low)), high=float(s.value(key + "/high", base.high)),
                centred=str(s.value(key + "/centred", base.centred)).lower() in ("true", "1"))
        except (TypeError, ValueError):  # a hand-edited settings file: the default, not a failure
            return base
        if stored.cmap not in COLORMAPS or stored.mode not in MODES:
            return base
        self._cache[name] = stored
        return stored

    def set(self, name: str, colouring: Colouring) -> None:
        self._cache[name] = colouring
        key = self._key(name)
        for field_name in ("cmap", "mode", "percentile", "low", "high", "centred"):
            self.settings.setValue(f"{key}/{field_name}", getattr(colouring, field_name))
