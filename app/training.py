"""The Train dialog: runs `sfcn train DATASET --out DIR ... --progress jsonl` as a separate process
(QProcess), plots its loss (log scale) and training and validation accuracy live against the step, can
cancel it, survives it crashing, and hands the finished model to the main window's picker.

Its other mode fine-tunes a model (the main window's current one) on a folder of corrected shapes (what Add
to dataset writes): `sfcn finetune MODEL --shapes DATASET -o DIR/model.safetensors --progress jsonl`, which
gives a category the model never saw a head of its own labels; the curves are then per epoch."""
from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from .plots import CurvePlot

KILL_AFTER_MS = 5000
DATASET_KEY = "training/dataset"  # QSettings: the dataset folder of the last run started
CORRECTED_KEY = "datasetFolder"  # QSettings: the folder Add to dataset wrote to last (app.editor)
MODES = (("train", "Train a new model"), ("finetune", "Fine-tune a model on the folder"))
MAX_LOG_LINES = 400


def train_arguments(dataset, out, categories, epochs, extra=()) -> list[str]:
    """The argument list after the Python interpreter: ``-m sfcn_core.cli train ...``."""
    args = ["-m", "sfcn_core.cli", "train", str(dataset), "--out", str(out), "--epochs", str(int(epochs)),
            "--progress", "jsonl"]
    if categories:
        args += ["--categories", *categories]
    return args + [str(a) for a in extra]


def finetune_arguments(model, dataset, out, categories, epochs, extra=()) -> list[str]:
    """The argument list after the Python interpreter: ``-m sfcn_core.cli finetune MODEL --shapes ...``,
    writing ``out``/model.safetensors."""
    args = ["-m", "sfcn_core.cli", "finetune", str(model), "--shapes", str(dataset), "-o",
            str(Path(out) / "model.safetensors"), "--epochs", str(int(epochs)), "--progress", "jsonl"]
    if categories:
        args += ["--categories", *categories]
    return args + [str(a) for a in extra]


def default_dataset(settings: QtCore.QSettings) -> str:
    """The dataset folder to offer: the last one used (if it still exists), else the development set where
    the viewer runs from a checkout with ../shared/data/psb beside it, else "" (an installed viewer)."""
    last = settings.value(DATASET_KEY, "") or ""
    if isinstance(last, str) and last and Path(last).is_dir():
        return last
    checkout = Path(__file__).resolve().parents[1]
    development = checkout.parent / "shared" / "data" / "psb"
    if (checkout / "pyproject.toml").is_file() and development.is_dir():
        return str(development)
    return ""


def process_environment() -> QtCore.QProcessEnvironment:
    """The training process's environment: the viewer's, unbuffered, and with the folder holding the
    `sfcn_core` the viewer imported first on the path when that is not a site-packages folder (a checkout
    run without installing), so the process trains with the same code from any working directory."""
    import site

    import sfcn_core

    env = QtCore.QProcessEnvironment.systemEnvironment()
    env.insert("PYTHONUNBUFFERED", "1")
    env.insert("PYTHONSAFEPATH", "1")  # Python >= 3.11: a stray numpy.py in the working folder is not imported
    source = Path(sfcn_core.__file__).resolve().parents[1]
    installed = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    if source not in installed:
        path = env.value("PYTHONPATH", "")
        env.insert("PYTHONPATH", os.pathsep.join([str(source)] + ([path] if path else [])))
    return env


def _number(record: dict, *keys):
    for key in keys:
        value = record.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    return None


def find_model(out_dir) -> Path | None:
    """The model a finished run left in ``out_dir``: the best checkpoint if named so, else the newest."""
    files = sorted(Path(out_dir).glob("*.safetensors"), key=lambda p: p.stat().st_mtime, reverse=True)
    if not files:
        return None
    for f in files:
        if f.name == "model.safetensors" or "best" in f.stem:
            return f
    return files[0]


class TrainingDialog(QtWidgets.QDialog):
    """Pick a labelled dataset folder, categories, epochs and an output folder; train; watch the curves."""

    modelReady = QtCore.Signal(str)
    stateChanged = QtCore.Signal(str)  # "running" | "finished" | "cancelled" | "crashed"

    def __init__(self, parent=None, settings: QtCore.QSettings | None = None):
        """``settings``: where the last dataset folder is kept; default the parent window's, else the
        viewer's own."""
        super().__init__(parent)
        if settings is None:
            settings = getattr(parent, "settings", None)
        self.settings = settings if settings is not None else QtCore.QSettings("sfcn", "sfcn-viewer")
        self.setWindowTitle("Train a model")
        self.resize(760, 620)
        self.process: QtCore.QProcess | None = None
        self.state = "idle"
        self.records: list[dict] = []
        self.log_lines: list[str] = []
        self._stdout_buffer = b""
        self._cancelling = False
        self.model_path: str | None = None

        self.dataset_edit = QtWidgets.QLineEdit()
        self.dataset_edit.setPlaceholderText("a labelled dataset folder (PSB, COSEG, labelled PLY)")
        dataset_button = QtWidgets.QPushButton("Browse…")
        dataset_button.clicked.connect(self._browse_dataset)
        self.dataset_edit.editingFinished.connect(self.fill_categories)
        self.category_list = QtWidgets.QListWidget()
        self.category_list.setMaximumHeight(110)
        self.category_list.setToolTip("Ticked categories are trained on; none ticked: the whole folder")
        self.epochs_spin = QtWidgets.QSpinBox()
        self.epochs_spin.setRange(1, 10000)
        self.epochs_spin.setValue(20)
        self.out_edit = QtWidgets.QLineEdit()
        self.out_edit.setPlaceholderText("folder for the model and its checkpoints")
        out_button = QtWidgets.QPushButton("Browse…")
        out_button.clicked.connect(self._browse_out)
        self.extra_edit = QtWidgets.QLineEdit()
        self.extra_edit.setPlaceholderText("more `sfcn train` options, e.g. --width 0.25")
        self.mode_combo = QtWidgets.QComboBox()
        for key, text in MODES:
            self.mode_combo.addItem(text, key)
        self.mode_combo.setToolTip("Fine-tune: the model learns the folder's shapes (a category it does not have "
                                   "becomes a new one with the folder's labels); the rest of it stays as it is")
        self.base_edit = QtWidgets.QLineEdit()
        self.base_edit.setPlaceholderText("the model to fine-tune (.safetensors): the one chosen for Segment")
        self.base_button = QtWidgets.QPushButton("Browse…")
        self.base_button.clicked.connect(self._browse_base)
        self.mode_combo.currentIndexChanged.connect(lambda _: self.set_mode(self.mode()))

        form = QtWidgets.QGridLayout()
        form.addWidget(QtWidgets.QLabel("Mode"), 5, 0)
        form.addWidget(self.mode_combo, 5, 1, 1, 2)
        form.addWidget(QtWidgets.QLabel("Model"), 6, 0)
        form.addWidget(self.base_edit, 6, 1)
        form.addWidget(self.base_button, 6, 2)
        form.addWidget(QtWidgets.QLabel("Dataset"), 0, 0)
        form.addWidget(self.dataset_edit, 0, 1)
        form.addWidget(dataset_button, 0, 2)
        form.addWidget(QtWidgets.QLabel("Categories"), 1, 0, QtCore.Qt.AlignTop)
        form.addWidget(self.category_list, 1, 1, 1, 2)
        form.addWidget(QtWidgets.QLabel("Epochs"), 2, 0)
        form.addWidget(self.epochs_spin, 2, 1)
        form.addWidget(QtWidgets.QLabel("Output"), 3, 0)
        form.addWidget(self.out_edit, 3, 1)
        form.addWidget(out_button, 3, 2)
        form.addWidget(QtWidgets.QLabel("Options"), 4, 0)
        form.addWidget(self.extra_edit, 4, 1, 1, 2)

        self.loss_plot = CurvePlot("training loss", "step", "loss", log_y=True)
        self.accuracy_plot = CurvePlot("accuracy", "step", "accuracy", y_range=(0.0, 1.0), legend="bottom")
        plots = QtWidgets.QHBoxLayout()
        plots.addWidget(self.loss_plot)
        plots.addWidget(self.accuracy_plot)
        self.status_label = QtWidgets.QLabel("Choose a dataset and an output folder, then Start.")
        self.status_label.setWordWrap(True)
        self.log_view = QtWidgets.QPlainTextEdit()
        self.log_view.setReadOnly(True)
        self.log_view.setMaximumBlockCount(MAX_LOG_LINES)
        self.log_view.setMaximumHeight(120)
        self.start_button = QtWidgets.QPushButton("Start")
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        close_button = QtWidgets.QPushButton("Close")
        self.start_button.clicked.connect(self.start)
        self.cancel_button.clicked.connect(self.cancel)
        close_button.clicked.connect(self.close)
        buttons = QtWidgets.QHBoxLayout()
        buttons.addStretch(1)
        for b in (self.start_button, self.cancel_button, close_button):
            buttons.addWidget(b)

        layout = QtWidgets.QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(plots, 1)
        layout.addWidget(self.status_label)
        layout.addWidget(self.log_view)
        layout.addLayout(buttons)
        default = default_dataset(self.settings)
        if default:
            self.dataset_edit.setText(default)
            self.fill_categories()
        self.set_mode("train")

    def mode(self) -> str:
        """"train" (a new model) or "finetune" (the Model on the folder)."""
        return self.mode_combo.currentData()

    def set_mode(self, mode: str) -> None:
        """Choose the mode; fine-tuning offers the folder Add to dataset wrote to last, where there is one."""
        self.mode_combo.blockSignals(True)
        self.mode_combo.setCurrentIndex(max(self.mode_combo.findData(mode), 0))
        self.mode_combo.blockSignals(False)
        tuning = self.mode() == "finetune"
        self.base_edit.setEnabled(tuning)
        self.base_button.setEnabled(tuning)
        self.extra_edit.setPlaceholderText(f"more `sfcn {'finetune' if tuning else 'train'}` options, e.g. "
                                           + ("--lr 3e-3" if tuning else "--width 0.25"))
        corrected = str(self.settings.value(CORRECTED_KEY, "") or "")
        if tuning and corrected and Path(corrected).is_dir() and self.folder(self.dataset_edit) != corrected:
            self.dataset_edit.setText(corrected)
            self.fill_categories()

    def set_base_model(self, path) -> None:
        """The model the fine-tuning starts from (the main window's current one)."""
        self.base_edit.setText(str(path) if path else "")

    # -- form ------------------------------------------------------------------------------
    def _browse_dataset(self):
        path = QtWidgets.QFileDialog.getExistingDirectory(self, "Labelled dataset folder", self.dataset_edit.text())
        if path:
            self.dataset_edit.setText(path)
            self.fill_categories()

    def _browse_base(self):
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Model to fine-tune", self.base_edit.text(),
                                                        "SFCN models (*.safetensors)")
        if path:
            self.base_edit.setText(path)

    def _browse_out(self):
        path = QtWidgets.QFileDialog.getExistingDirectory(self, "Output folder", self.out_edit.text())
        if path:
            self.out_edit.setText(path)

    def fill_categories(self) -> None:
        """List the dataset folder's category subfolders, none ticked."""
        self.category_list.clear()
        root = Path(self.folder(self.dataset_edit))
        if not root.is_dir():
            return
        for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            item = QtWidgets.QListWidgetItem(sub.name)
            item.setFlags(item.flags() | QtCore.Qt.ItemIsUserCheckable)
            item.setCheckState(QtCore.Qt.Unchecked)
            self.category_list.addItem(item)

    def set_categories(self, names) -> None:
        wanted = set(names)
        first = None
        for i in range(self.category_list.count()):
            item = self.category_list.item(i)
            item.setCheckState(QtCore.Qt.Checked if item.text() in wanted else QtCore.Qt.Unchecked)
            if first is None and item.text() in wanted:
                first = item
        if first is not None:
            self.category_list.scrollToItem(first)

    def categories(self) -> list[str]:
        return [self.category_list.item(i).text() for i in range(self.category_list.count())
                if self.category_list.item(i).checkState() == QtCore.Qt.Checked]

    # -- process ---------------------------------------------------------------------------
    def is_running(self) -> bool:
        return self.process is not None and self.process.state() != QtCore.QProcess.NotRunning

    def folder(self, edit: QtWidgets.QLineEdit) -> str:
        """The folder typed in ``edit`` as an absolute path ("~" expanded, relative to the viewer's working
        directory as `fill_categories` reads it), so the process reads the same one from its own."""
        return os.path.abspath(os.path.expanduser(edit.text())) if edit.text() else ""

    def command(self) -> list[str]:
        """The training command; a ValueError saying what is wrong when the Options cannot be split as a
        shell would (an unbalanced quote)."""
        import shlex

        try:
            extra = shlex.split(self.extra_edit.text())
        except ValueError as exc:
            raise ValueError(f"Options: {str(exc).lower()} in {self.extra_edit.text()}") from None
        if self.mode() == "finetune":
            return [sys.executable] + finetune_arguments(self.folder(self.base_edit), self.folder(self.dataset_edit),
                                                         self.folder(self.out_edit), self.categories(),
                                                         self.epochs_spin.value(), extra)
        return [sys.executable] + train_arguments(self.folder(self.dataset_edit), self.folder(self.out_edit),
                                                  self.categories(), self.epochs_spin.value(), extra)

    def start(self) -> bool:
        if self.is_running():
            return False
        if not self.dataset_edit.text() or not self.out_edit.text():
            self._set_status("idle", "Choose a dataset folder and an output folder first.")
            return False
        if self.mode() == "finetune" and not self.base_edit.text():
            self._set_status("idle", "Choose the model to fine-tune first (Model).")
            return False
        try:
            program, *args = self.command()
        except ValueError as exc:
            self._set_status("idle", f"{exc}: nothing started.")
            return False
        # the run is this interpreter's: where it has no torch the process would only fail (found, not imported:
        # importing torch here would hold the GUI for seconds)
        if importlib.util.find_spec("torch") is None:
            self._set_status("idle", "Training needs PyTorch, which is not installed here: pip install "
                                     "'sfcn-viewer[train]' (or pip install torch). Nothing started.")
            return False
        self.records, self.log_lines, self._stdout_buffer = [], [], b""
        self.loss_plot.clear()
        self.accuracy_plot.clear()
        self.log_view.clear()
        self.model_path = None
        self._cancelling = False
        self.settings.setValue(DATASET_KEY, self.folder(self.dataset_edit))
        if self.process is not None:
            self.process.deleteLater()  # the finished run's; one process object at a time
        process = QtCore.QProcess(self)
        # the paths it gets are absolute and `-m sfcn_core.cli` finds the package through its path, so any
        # folder works: the user's home, which is there whether the viewer runs installed or from a checkout
        process.setWorkingDirectory(QtCore.QDir.homePath())
        process.setProcessEnvironment(process_environment())
        process.readyReadStandardOutput.connect(self._read_stdout)
        process.readyReadStandardError.connect(self._read_stderr)
        process.finished.connect(self._on_finished)
        process.errorOccurred.connect(self._on_error)
        self.process = process
        self._append_log("$ " + " ".join([Path(program).name] + args))
        process.start(program, args)
        self.start_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self._set_status("running", "Fine-tuning…" if self.mode() == "finetune" else "Training…")
        return True

    def cancel(self) -> None:
        if not self.is_running():
            return
        self._cancelling = True
        self._set_status("running", "Cancelling…")
        self.process.terminate()
        process = self.process  # the kill is for this run, never for one started after it
        QtCore.QTimer.singleShot(KILL_AFTER_MS, process, lambda: self._kill_if_running(process))

    @staticmethod
    def _kill_if_running(process: QtCore.QProcess) -> None:
        if process.state() != QtCore.QProcess.NotRunning:
            process.kill()

    def stop_process(self) -> None:
        """Stop the run now and wait for it (the window is closing)."""
        if self.is_running():
            self._cancelling = True
            self.process.terminate()
            if not self.process.waitForFinished(3000):
                self.process.kill()
                self.process.waitForFinished(3000)

    def _read_stdout(self):
        self._stdout_buffer += bytes(self.process.readAllStandardOutput())
        *lines, self._stdout_buffer = self._stdout_buffer.split(b"\n")
        for raw in lines:
            self._handle_line(raw.decode("utf-8", "replace").strip())

    def _read_stderr(self):
        text = bytes(self.process.readAllStandardError()).decode("utf-8", "replace")
        for line in text.replace("\r", "\n").split("\n"):
            if line.strip():
                self._append_log(line.rstrip())

    def _handle_line(self, line: str) -> None:
        if not line:
            return
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            self._append_log(line)
            return
        if not isinstance(record, dict):
            self._append_log(line)
            return
        self.records.append(record)
        x = _number(record, "step")  # `sfcn train` numbers steps globally, epochs carry the last step
        if x is None:
            x = float(len(self.records))
        if isinstance(record.get("model"), str):
            self.model_path = record["model"]
        if record.get("event") == "done":  # its accuracy is the best epoch's, already plotted
            self._set_status("running", "Training finished; writing the model…")
            return
        event = record.get("event")
        # steps carry the loss and training accuracy, epochs the validation accuracy (their loss and
        # training accuracy are means of the steps already drawn); `sfcn finetune` reports epochs only, with
        # no step: those carry the loss and training accuracy themselves
        if event in (None, "step") or (event == "epoch" and "step" not in record):
            loss = _number(record, "loss", "train_loss")
            if loss is not None:
                self.loss_plot.add_point("loss", x, loss)
            train_acc = _number(record, "train_accuracy", "train_acc", "accuracy")
            if train_acc is not None:
                self.accuracy_plot.add_point("train", x, train_acc)
        if event in (None, "epoch"):
            val_acc = _number(record, "val_accuracy", "validation_accuracy", "val_acc")
            if val_acc is not None:
                self.accuracy_plot.add_point("validation", x, val_acc)
        if event == "prepare":
            self._set_status("running", f"Preparing shapes (features, pyramids): {record.get('done')} of "
                                        f"{record.get('total')}")
            return
        if event not in (None, "step", "epoch"):
            return
        parts = [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in record.items()
                 if isinstance(v, (int, float, str)) and not isinstance(v, bool)]
        self._set_status("running", "Training: " + ", ".join(parts[:8]))

    def _append_log(self, line: str) -> None:
        self.log_lines.append(line)
        del self.log_lines[:-MAX_LOG_LINES]
        self.log_view.appendPlainText(line)

    def _on_error(self, error):
        if error == QtCore.QProcess.FailedToStart:
            self._finish("crashed", f"The training process could not start: {self.process.errorString()}")

    def _on_finished(self, code: int, status):
        self._read_stdout()
        if self._stdout_buffer:
            self._handle_line(self._stdout_buffer.decode("utf-8", "replace").strip())
            self._stdout_buffer = b""
        if self._cancelling:
            self._finish("cancelled", "Training cancelled.")
            return
        if status == QtCore.QProcess.CrashExit or code != 0:
            last = next((line for line in reversed(self.log_lines) if line.strip() and not line.startswith("$ ")), "")
            how = "crashed" if status == QtCore.QProcess.CrashExit else f"stopped with exit code {code}"
            self._finish("crashed", f"The training process {how}. {last}".strip())
            return
        model = Path(self.model_path) if self.model_path else find_model(self.folder(self.out_edit))
        if model is None or not model.exists():
            self._finish("crashed", f"Training finished but left no model in {self.out_edit.text()}.")
            return
        self.model_path = str(model)
        self._finish("finished", f"Finished: {model} was added to the model picker.")
        self.modelReady.emit(str(model))

    def _finish(self, state: str, message: str) -> None:
        self.start_button.setEnabled(True)
        self.cancel_button.setEnabled(False)
        self._set_status(state, message)

    def _set_status(self, state: str, message: str) -> None:
        self.state = state
        self.status_label.setText(message)
        self.stateChanged.emit(state)

    def closeEvent(self, event):
        # closing the dialog leaves a run going; the main window stops it when it closes
        super().closeEvent(event)
