"""Pictures of motor primitives in the style of the paper's Figure 3.

Each primitive is a ring of 50 actuators at angles ``2 pi j / 50``: filled
circles are actuators the primitive turns on (firing probability > 0.5),
empty circles those it leaves off; a ray from each actuator that acts shows the
velocity vector it produces, and the arrow in the centre the resulting
movement (its speed is written below).
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from envs import ACTUATOR_SPEED, MODIFIED_ACTUATOR_SPEED, RoomConfig  # noqa: E402
from envs.dynamics import ACTUATOR_DIRECTIONS, commanded_velocity, effective_actuators  # noqa: E402


def primitive_figure(
    probabilities: np.ndarray,
    modified: bool = False,
    title: str | None = None,
    speeds: np.ndarray | None = None,
):
    """A matplotlib figure of primitives with firing probabilities ``[P, 50]``.

    ``speeds`` (``[P]``), if given, are written under each primitive (e.g. the
    expected speed of the stochastic primitive); otherwise the speed of the
    thresholded pattern is.
    """
    probabilities = np.asarray(probabilities, dtype=float)
    n = probabilities.shape[0]
    cols = min(n, 5)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.4 * rows), squeeze=False)
    ring = ACTUATOR_DIRECTIONS
    speed = MODIFIED_ACTUATOR_SPEED if modified else ACTUATOR_SPEED
    config = RoomConfig(modified=modified)
    for index, ax in enumerate(axes.flat):
        ax.set_axis_off()
        if index >= n:
            continue
        pattern = probabilities[index] > 0.5
        acts = effective_actuators(pattern, modified)
        for j in np.flatnonzero(acts):
            start, end = ring[j], ring[j] * (1 + 1.6 * speed)
            ax.plot([start[0], end[0]], [start[1], end[1]], color="tab:blue", lw=1)
        ax.scatter(
            ring[:, 0],
            ring[:, 1],
            s=18,
            facecolors=np.where(pattern, "k", "none"),
            edgecolors="k",
            linewidths=0.6,
        )
        velocity = commanded_velocity(pattern, config)
        norm = float(np.hypot(*velocity))
        if norm > 0:
            ax.arrow(
                0,
                0,
                *(0.8 * velocity / 3.98),
                width=0.02,
                color="tab:red",
                length_includes_head=True,
            )
        value = norm if speeds is None else float(speeds[index])
        ax.set_title(f"P{index + 1}: {value:.2f}", fontsize=9)
        ax.set_xlim(-1.5, 1.5)
        ax.set_ylim(-1.5, 1.5)
        ax.set_aspect("equal")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def figure_to_array(fig) -> np.ndarray:
    """Render a figure to uint8 ``[H, W, 3]`` and close it."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
