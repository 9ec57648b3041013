"""The Colours panel of a scalar quantity: colormap, range (full, percentile clamp, manual), centred at 0,
and the quantity's histogram with the range drawn over it (drag its edges to set a manual range)."""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from .colouring import COLORMAPS, DIVERGING, MODES, Colouring, colour_range, histogram
from .document import SCALAR

MODE_TEXT = {"full": "full range", "percentile": "percentile clamp", "manual": "manual"}


class ColourPanel(QtWidgets.QGroupBox):
    """Emits ``colouringChanged(name, Colouring)`` when the user changes the shown quantity's colours."""

    colouringChanged = QtCore.Signal(str, object)

    def __init__(self, parent=None):
        super().__init__("Colours", parent)
        grid = QtWidgets.QGridLayout(self)
        self.cmap_combo = QtWidgets.QComboBox()
        for name in COLORMAPS:
            self.cmap_combo.addItem(name + (" (diverging)" if name in DIVERGING else ""), name)
        self.centred_check = QtWidgets.QCheckBox("Centre at 0")
        self.centred_check.setToolTip("A range symmetric about 0, for signed fields on a diverging map")
        self.mode_combo = QtWidgets.QComboBox()
        for mode in MODES:
            self.mode_combo.addItem(MODE_TEXT[mode], mode)
        self.percentile_spin = QtWidgets.QDoubleSpinBox()
        self.percentile_spin.setRange(0.0, 49.0)
        self.percentile_spin.setDecimals(1)
        self.percentile_spin.setSingleStep(0.5)
        self.percentile_spin.setSuffix(" %")
        self.percentile_spin.setToolTip("Clamp the colours to the [p, 100 - p] percentiles of the values")
        self.low_spin, self.high_spin = (QtWidgets.QDoubleSpinBox() for _ in range(2))
        for spin in (self.low_spin, self.high_spin):
            spin.setRange(-1e6, 1e6)  # set to the quantity's values in set_quantity
            spin.setDecimals(4)
            spin.setMinimumWidth(60)
            spin.setSizePolicy(QtWidgets.QSizePolicy.Ignored, QtWidgets.QSizePolicy.Fixed)
            spin.setKeyboardTracking(False)
        self.plot = pg.PlotWidget(background="#fbfbfb")
        self.plot.setFixedHeight(110)
        self.plot.setSizePolicy(QtWidgets.QSizePolicy.Ignored, QtWidgets.QSizePolicy.Fixed)  # not its 640-px hint
        self.plot.setMouseEnabled(False, False)
        self.plot.hideButtons()
        self.plot.getPlotItem().hideAxis("left")
        self.bars = pg.PlotDataItem(stepMode="center", fillLevel=0, brush=(90, 110, 160, 150), pen=(60, 70, 110))
        self.plot.addItem(self.bars)
        self.region = pg.LinearRegionItem(brush=(255, 170, 0, 50))
        self.plot.addItem(self.region)
        self.range_label = QtWidgets.QLabel("")
        self.range_label.setWordWrap(True)
        for combo in (self.cmap_combo, self.mode_combo):
            combo.setSizeAdjustPolicy(QtWidgets.QComboBox.AdjustToMinimumContentsLengthWithIcon)
            combo.setMinimumContentsLength(8)
        grid.addWidget(QtWidgets.QLabel("Colormap"), 0, 0)
        grid.addWidget(self.cmap_combo, 0, 1)
        grid.addWidget(self.centred_check, 0, 2)
        grid.addWidget(QtWidgets.QLabel("Range"), 1, 0)
        grid.addWidget(self.mode_combo, 1, 1)
        grid.addWidget(self.percentile_spin, 1, 2)
        grid.addWidget(self.low_spin, 2, 1)
        grid.addWidget(self.high_spin, 2, 2)
        grid.addWidget(QtWidgets.QLabel("Low / high"), 2, 0)
        grid.addWidget(self.plot, 3, 0, 1, 3)
        grid.addWidget(self.range_label, 4, 0, 1, 3)
        self.name = ""
        self.values: np.ndarray | None = None
        self.full = (0.0, 1.0)
        self.colouring = Colouring()
        self._filling = False
        self.cmap_combo.currentIndexChanged.connect(self._from_widgets)
        self.mode_combo.currentIndexChanged.connect(self._from_widgets)
        self.centred_check.toggled.connect(self._from_widgets)
        self.percentile_spin.valueChanged.connect(self._from_widgets)
        self.low_spin.valueChanged.connect(self._from_manual)
        self.high_spin.valueChanged.connect(self._from_manual)
        self.region.sigRegionChangeFinished.connect(self._from_region)
        self.set_quantity(None)

    def set_quantity(self, q, colouring: Colouring | None = None) -> None:
        """Show ``q``'s (a scalar `Quantity`, or None: the panel is disabled) colours and histogram."""
        self.setEnabled(q is not None)
        self.name = "" if q is None else q.name
        self.values = None if q is None else q.values
        self.full = (0.0, 1.0) if q is None else q.colour_range()
        self.colouring = colouring or Colouring()
        if q is None:
            self.bars.setData([0, 1], [0])
            self.range_label.setText("a scalar quantity's colours")
        else:
            counts, edges = histogram(q.values)
            self.bars.setData(edges, counts)
            span = max(abs(self.full[0]), abs(self.full[1]), 1e-9)
            for spin in (self.low_spin, self.high_spin):
                self._filling = True
                spin.setRange(-100 * span, 100 * span)
                spin.setDecimals(max(0, min(8, 4 - int(np.floor(np.log10(span))))))
                self._filling = False
        self._fill()

    def shown_range(self) -> tuple[float, float]:
        """The (low, high) the view maps under the current colouring."""
        if self.values is None:
            return self.full
        return colour_range(self.values, self.colouring, self.full)

    def _fill(self) -> None:
        self._filling = True
        c = self.colouring
        self.cmap_combo.setCurrentIndex(max(self.cmap_combo.findData(c.cmap), 0))
        self.mode_combo.setCurrentIndex(max(self.mode_combo.findData(c.mode), 0))
        self.centred_check.setChecked(c.centred)
        self.percentile_spin.setValue(c.percentile)
        self.percentile_spin.setEnabled(c.mode == "percentile")
        lo, hi = self.shown_range()
        self.low_spin.setValue(lo)
        self.high_spin.setValue(hi)
        self.region.setRegion((lo, hi))
        if self.values is not None:
            self.range_label.setText(f"colours {lo:.4g} .. {hi:.4g} (values {self.full[0]:.4g} .. {self.full[1]:.4g})")
        self._filling = False

    def _emit(self, colouring: Colouring) -> None:
        self.colouring = colouring
        self._fill()
        if self.name:
            self.colouringChanged.emit(self.name, colouring)

    def _from_widgets(self, *_):
        if self._filling:
            return
        self._emit(self.colouring.with_(
            cmap=self.cmap_combo.currentData(), mode=self.mode_combo.currentData(),
            centred=self.centred_check.isChecked(), percentile=float(self.percentile_spin.value())))

    def _from_manual(self, *_):
        if self._filling:
            return
        self._emit(self.colouring.with_(mode="manual", centred=False, low=float(self.low_spin.value()),
                                        high=float(self.high_spin.value())))

    def _from_region(self, *_):
        if self._filling:
            return
        lo, hi = self.region.getRegion()
        self._emit(self.colouring.with_(mode="manual", centred=False, low=float(lo), high=float(hi)))


class ColourController(QtCore.QObject):
    """Keeps the panel, the per-name store (`ColouringStore`) and the view in step: the view colours each
    scalar quantity by its stored colouring; the panel shows the shown quantity's and edits it."""

    def __init__(self, panel: ColourPanel, store, viewport, parent=None):
        super().__init__(parent)
        self.panel, self.store, self.viewport = panel, store, viewport
        panel.colouringChanged.connect(self._changed)

    def colouring_for(self, q) -> Colouring | None:
        """The stored colouring of a scalar quantity (None for a categorical one or None)."""
        if q is None or q.kind != SCALAR:
            return None
        return self.store.get(q.name, q.values, q.cmap)

    def show(self, q) -> None:
        """``q`` is now shown: colour the view by its colouring and show it in the panel."""
        colouring = self.colouring_for(q)
        self.viewport.show_quantity(q, colouring)
        self.panel.set_quantity(q if colouring is not None else None, colouring)

    def _changed(self, name: str, colouring: Colouring) -> None:
        self.store.set(name, colouring)
        q = self.viewport.quantity
        if q is not None and q.name == name:
            self.viewport.show_quantity(q, colouring)
