"""app.colouring without a window: colour ranges (full, percentile, manual, centred), defaults for signed
fields, the histogram, colormap tables, and the per-name store in a real QSettings file."""
from __future__ import annotations

import numpy as np
from PySide6 import QtCore

from app.colouring import (
    COLORMAPS,
    DIVERGING,
    Colouring,
    ColouringStore,
    colormap_table,
    colour_range,
    default_colouring,
    histogram,
    percentile_range,
)
from sfcn_core.read_mesh import load_mesh


def test_ranges_on_a_real_field(sample_mesh_path):
    areas = load_mesh(sample_mesh_path).face_areas  # a skewed, positive field
    full = (float(areas.min()), float(areas.max()))
    assert colour_range(areas, Colouring(), full) == full
    np.testing.assert_allclose(colour_range(areas, Colouring(mode="percentile", percentile=5), full),
                               np.percentile(areas, [5, 95]))
    assert percentile_range(areas, 0) == full
    assert colour_range(areas, Colouring(mode="manual", low=0.5, high=0.2), full)[1] > 0.5  # never empty
    signed = areas - np.median(areas)
    lo, hi = colour_range(signed, default_colouring(signed), (float(signed.min()), float(signed.max())))
    assert lo == -hi == -float(np.abs(signed).max())
    assert default_colouring(signed).cmap in DIVERGING and not default_colouring(areas).centred
    with_nan = np.where(np.arange(areas.size) % 7 == 0, np.nan, areas)
    counts, edges = histogram(with_nan)
    assert counts.sum() == np.isfinite(with_nan).sum() and edges[0] == np.nanmin(with_nan)
    assert percentile_range(np.full(4, np.nan), 2) == (0.0, 1.0)


def test_colormap_tables_are_matplotlibs():
    from matplotlib import colormaps

    for name in COLORMAPS:
        table = colormap_table(name)
        assert table.shape == (256, 3)
        np.testing.assert_allclose(table[-1] / 255, colormaps[name](1.0)[:3], atol=1 / 255)


def test_store_round_trip_and_bad_values(tmp_path):
    path = str(tmp_path / "settings.ini")
    store = ColouringStore(QtCore.QSettings(path, QtCore.QSettings.IniFormat))
    chosen = Colouring(cmap="magma", mode="percentile", percentile=3.5, low=-1.0, high=2.0, centred=True)
    store.set("shape_context[7]", chosen)
    store.settings.sync()
    again = ColouringStore(QtCore.QSettings(path, QtCore.QSettings.IniFormat))
    assert again.get("shape_context[7]", np.ones(3)) == chosen
    # a hand-edited file: an unknown colormap or a number that is not one gives the default, no error
    settings = QtCore.QSettings(path, QtCore.QSettings.IniFormat)
    settings.setValue("colours/agd/cmap", "nosuchmap")
    settings.setValue("colours/x/cmap", "viridis")
    settings.setValue("colours/x/percentile", "lots")
    settings.sync()
    fresh = ColouringStore(QtCore.QSettings(path, QtCore.QSettings.IniFormat))
    assert fresh.get("agd", np.ones(3)) == Colouring()
    assert fresh.get("x", np.array([-1.0, 1.0])) == default_colouring(np.array([-1.0, 1.0]))
