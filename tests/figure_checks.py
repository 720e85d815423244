"""Checks on written figures that a blank or broken file fails (not "the file is big")."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def assert_drawn_png(path: Path, min_side: int = 200, min_colours: int = 10) -> None:
    """``path`` decodes as a PNG of a whole figure with something drawn on it.

    (What a figure shows is tested by hand on the figure objects in test_plot.py; a
    file written by the command must at least be a real, non-blank picture.)
    """
    from matplotlib import image

    pixels = image.imread(path, format="png")  # raises on anything but a PNG
    height, width = pixels.shape[:2]
    assert height >= min_side and width >= min_side, f"{path.name}: {pixels.shape}"
    rgb = np.round(pixels[..., :3].reshape(-1, 3) * 255).astype(np.uint8)
    colours = len(np.unique(rgb, axis=0))
    assert colours >= min_colours, f"{path.name}: {colours} colours; a blank figure?"
