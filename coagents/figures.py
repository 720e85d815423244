"""Figures the toolkit draws, from the task's side.

The LIDAR room's pictures (motor primitives in the style of the paper's
Figure 3, a room frame with a legend) live with the task, in
:mod:`envs.figures`; this module keeps their old import path and the generic
:func:`figure_to_array`.
"""

from __future__ import annotations

from envs.figures import environment_figure, figure_to_array, primitive_figure, thresholded_speeds

__all__ = ["environment_figure", "figure_to_array", "primitive_figure", "thresholded_speeds"]
