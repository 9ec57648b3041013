"""The model chooser: lists the bundled models and the user's (remembered in QSettings), loads the chosen
one off the GUI thread and fills the category list from it."""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore

from . import tasks
from .tasks import BUNDLED

MAX_MODELS = 10
AUTOMATIC = "Automatic"


def model_label(path) -> str:
    """The picker's name of a user's model file: its folder and stem ("human_run/model"), since `sfcn
    train` names every model it writes model.safetensors."""
    path = Path(path)
    return f"{path.parent.name}/{path.stem}" if path.parent.name else path.stem


class ModelChooser(QtCore.QObject):
    """Drives the model panel's model and category combos.

    ``models``: path (or BUNDLED) -> the list of `LoadedModel`s read from it. ``modelReady(path)``: the
    chosen model is loaded and its categories are listed. ``error(title, message)``: a model was refused
    (and taken off the list).
    """

    modelReady = QtCore.Signal(str)
    error = QtCore.Signal(str, str)

    def __init__(self, panel, settings: QtCore.QSettings, runner, parent=None):
        super().__init__(parent)
        self.panel, self.settings, self.runner = panel, settings, runner
        self.models: dict[str, list] = {}
        self.bundled: list[str] = []  # the bundled model files listed, which the BUNDLED entry stands for
        panel.model_combo.currentIndexChanged.connect(self._on_chosen)

    def fill(self) -> None:
        """List the bundled models, then the user's that still exist; choose the first."""
        from sfcn_core.models import bundled_model_paths

        combo = self.panel.model_combo
        combo.blockSignals(True)
        combo.clear()
        paths = list(bundled_model_paths())
        self.bundled = [str(p) for p in paths]
        if len(paths) > 1:
            combo.addItem("bundled models (automatic)", BUNDLED)
        for path in paths:
            combo.addItem(Path(path).stem, str(path))
        for path in self._user_models():
            if Path(path).exists() and combo.findData(path) < 0:
                combo.addItem(model_label(path), path)
                combo.setItemData(combo.count() - 1, path, QtCore.Qt.ToolTipRole)
        if combo.count() == 0:
            combo.addItem("no model: load or train one", None)
        combo.blockSignals(False)
        self._on_chosen(combo.currentIndex())

    def add(self, path, remember: bool = True) -> None:
        """Add a model file to the picker and choose it (a file that cannot be used shows why)."""
        path = str(Path(path).resolve())
        combo = self.panel.model_combo
        if combo.count() == 1 and combo.itemData(0) is None:
            combo.clear()
        index = combo.findData(path)
        if index < 0:
            combo.addItem(model_label(path), path)
            index = combo.count() - 1
            combo.setItemData(index, path, QtCore.Qt.ToolTipRole)
        if remember:
            self.settings.setValue("userModels", ([path] + [p for p in self._user_models() if p != path])[:MAX_MODELS])
        self.models.pop(path, None)  # a retrained file is read again
        combo.blockSignals(True)
        combo.setCurrentIndex(index)
        combo.blockSignals(False)
        self._on_chosen(index)

    def current_path(self) -> str | None:
        """The chosen entry: a model file, BUNDLED, or None when there is no model."""
        return self.panel.model_combo.currentData()

    def current_models(self) -> list | None:
        """The chosen entry's loaded models; None while they load or when they could not be."""
        path = self.current_path()
        return None if path is None else self.models.get(path)

    def model_paths(self) -> list[str] | None:
        """The chosen model files as `sfcn_core.pipeline.segment` takes them: for BUNDLED the bundled files
        this chooser listed (so the compute process reads the models whose categories the list shows);
        None when there is no model."""
        path = self.current_path()
        if path is None:
            return None
        return list(self.bundled) if path == BUNDLED else [path]

    def category(self) -> str | None:
        """The chosen category; None = automatic."""
        return self.panel.category_combo.currentData()

    def set_category(self, category: str | None) -> None:
        combo = self.panel.category_combo
        combo.setCurrentIndex(max(combo.findData(category), 0) if category else 0)

    def _user_models(self) -> list[str]:
        value = self.settings.value("userModels", []) or []
        return [str(value)] if isinstance(value, str) else [str(p) for p in value]

    def _on_chosen(self, _index) -> None:
        path = self.current_path()
        combo = self.panel.category_combo
        combo.clear()
        combo.addItem(AUTOMATIC, None)
        if path is None:
            return
        if path in self.models:
            self._show(path, self.models[path])
            return
        job = self.runner.start("model", tasks.load_models, path, tag=path,
                                on_success=self._show, on_failure=self._refused)
        if job is None:  # another model is loading: look again when it is done
            self.runner.get("model").done.connect(lambda: self._on_chosen(None))

    def _refused(self, path, message) -> None:
        self.error.emit("Cannot load the model", message)
        combo = self.panel.model_combo
        index = combo.findData(path)
        if index >= 0 and path != BUNDLED:
            combo.removeItem(index)
            self.settings.setValue("userModels", [p for p in self._user_models() if p != path])

    def _show(self, path, models) -> None:
        self.models[path] = models
        if path != self.current_path():
            return
        combo = self.panel.category_combo
        combo.clear()
        combo.addItem(AUTOMATIC, None)
        for c in sorted({c for m in models for c in m.categories}):
            combo.addItem(c, c)
        self.modelReady.emit(path)
