"""The question the viewer asks when the automatic category is not confident: an inline bar (never a modal
dialog, so the segmentation it doubts stays in view) naming the three most likely categories with their
probabilities, one button each to segment again as that category, and Keep."""
from __future__ import annotations

from PySide6 import QtCore, QtWidgets

TOP = 3


def top_categories(scores: dict[str, float], n: int = TOP) -> list[tuple[str, float]]:
    """The ``n`` highest (category, probability) pairs, highest first (ties by name)."""
    return sorted(scores.items(), key=lambda cv: (-cv[1], cv[0]))[:n]


def scores_text(scores: dict[str, float], n: int = TOP) -> str:
    """"Human 0.62, Teddy 0.21, Bust 0.08": the top ``n`` as the status line and the bar show them."""
    return ", ".join(f"{c} {v:.2f}" for c, v in top_categories(scores, n))


class CategoryPrompt(QtWidgets.QFrame):
    """Hidden until `ask` is called for a segmentation whose automatic category is not confident.

    ``chosen(category)``: a category button was pressed (the window segments again as it); Keep (or a new
    mesh, or a new Segment) hides the bar. ``buttons``: the category buttons shown, highest first."""

    chosen = QtCore.Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setFrameShape(QtWidgets.QFrame.StyledPanel)
        self.setStyleSheet("CategoryPrompt { background: palette(alternate-base); }")
        self.label = QtWidgets.QLabel()
        self.label.setWordWrap(True)
        self.button_row = QtWidgets.QHBoxLayout()
        self.keep_button = QtWidgets.QPushButton("Keep")
        self.keep_button.setToolTip("Keep this segmentation and its category")
        self.keep_button.clicked.connect(self.hide)
        layout = QtWidgets.QVBoxLayout(self)
        layout.addWidget(self.label)
        layout.addLayout(self.button_row)
        self.buttons: list[QtWidgets.QPushButton] = []
        self.hide()

    def ask(self, category: str, scores: dict[str, float]) -> None:
        """Show the bar for a segmentation made as ``category`` with these automatic ``scores``."""
        for button in self.buttons:
            self.button_row.removeWidget(button)
            button.deleteLater()
        self.button_row.removeWidget(self.keep_button)
        self.label.setText(f"No category fits this mesh well; it was segmented as <b>{category}</b>, a guess "
                           f"({scores_text(scores)}). Segment it as:")
        self.buttons = []
        for name, value in top_categories(scores):
            button = QtWidgets.QPushButton(f"{name} {value:.2f}")
            button.setToolTip(f"Segment again as {name}")
            button.clicked.connect(lambda _checked=False, c=name: self._choose(c))
            self.button_row.addWidget(button)
            self.buttons.append(button)
        self.button_row.addWidget(self.keep_button)
        self.show()

    def _choose(self, category: str) -> None:
        self.hide()
        self.chosen.emit(category)
