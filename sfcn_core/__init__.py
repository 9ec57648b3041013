"""SFCN: mesh segmentation with a Shape Fully Convolutional Network. The library: no Qt in here."""

__version__ = "0.1.0"
