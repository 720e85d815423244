"""Pictures of the LIDAR room's motor primitives and of a room, for papers and TensorBoard.

:func:`primitive_figure` draws primitives in the style of the paper's Figure
3. Each primitive is a ring of 50 actuators at angles ``2 pi j / 50``: filled
circles are actuators its *thresholded pattern* turns on (firing probability
> 0.5), empty circles the others; a ray from each actuator of that pattern
that acts shows the velocity it produces, and the arrow in the centre the
pattern's resulting velocity.

Two speeds describe a primitive, and each is written on the figure under its
own name (one definition per label):

* **thresholded**: the noise-free speed of the thresholded pattern (the
  arrow);
* **expected**: the mean noise-free speed of the stochastic primitive's
  draws (each actuator on with its probability), what the agent gets on
  average when it selects the primitive; estimated by
  :func:`envs.task.expected_primitive_speeds`.

:func:`environment_figure` shows a rendered frame with a legend of what it
draws.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from envs import render  # noqa: E402
from envs.dynamics import ACTUATOR_DIRECTIONS, commanded_velocity, effective_actuators  # noqa: E402
from envs.room_config import ACTUATOR_SPEED, MODIFIED_ACTUATOR_SPEED, RoomConfig  # noqa: E402

#: the legend under every primitive figure: what each number means
SPEED_NOTE = {
    "thresholded": "thresholded: noise-free speed of the pattern p > 0.5 (the arrow)",
    "expected": "expected: mean noise-free speed of the primitive's Bernoulli draws",
}


def thresholded_speeds(probabilities: np.ndarray, modified: bool = False) -> np.ndarray:
    """Noise-free speed ``[P]`` of each thresholded pattern ``probabilities[P, 50] > 0.5``."""
    pattern = np.asarray(probabilities, dtype=float) > 0.5
    velocity = commanded_velocity(pattern, RoomConfig(modified=modified))
    return np.hypot(velocity[..., 0], velocity[..., 1])


def primitive_figure(
    probabilities: np.ndarray,
    modified: bool = False,
    title: str | None = None,
    expected: np.ndarray | None = None,
):
    """A matplotlib figure of primitives with firing probabilities ``[P, 50]``.

    Each panel is titled ``P<i>`` (zero-padded) with the thresholded
    pattern's speed and, if ``expected`` (``[P]``) is given, the primitive's
    expected speed, each labelled; a note under the panels defines both.
    """
    probabilities = np.asarray(probabilities, dtype=float)
    n = probabilities.shape[0]
    width = max(2, len(str(n)))
    cols = min(n, 5)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.5 * rows + 0.5), squeeze=False)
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
        label = f"P{index + 1:0{width}d}\nthresholded {norm:.2f}"
        if expected is not None:
            label += f"\nexpected {float(expected[index]):.2f}"
        ax.set_title(label, fontsize=8)
        ax.set_xlim(-1.5, 1.5)
        ax.set_ylim(-1.5, 1.5)
        ax.set_aspect("equal")
    notes = [SPEED_NOTE["thresholded"]]
    if expected is not None:
        notes.append(SPEED_NOTE["expected"])
    fig.text(0.5, 0.01, "; ".join(notes), ha="center", va="bottom", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


def _rgb(color: tuple[int, int, int]) -> tuple[float, float, float]:
    return tuple(c / 255 for c in color)


def environment_figure(frame: np.ndarray, modified: bool = False, title: str | None = None):
    """A rendered room frame (uint8 ``[H, W, 3]``) with a legend of what it shows."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.imshow(frame)
    ax.set_axis_off()
    handles = [
        Patch(color=_rgb(render._GOAL), label="goal (terminal disc)"),
        Line2D(
            [],
            [],
            marker="o",
            ls="",
            mfc="none",
            mec=_rgb(render._SHAPING),
            mew=2,
            label="shaping point q",
        ),  # fmt: skip
        Line2D([], [], color=_rgb(render._RAY), label="LIDAR rays"),
        Line2D([], [], color=_rgb(render._SPOKE_ON), lw=2, label="actuator on (acting)"),
        Line2D([], [], color=_rgb(render._SPOKE_OFF), label="actuator off"),
        Line2D([], [], marker="o", ls="", color=_rgb(render._AGENT), label="agent"),
    ]
    if modified:
        handles.insert(
            4,
            Line2D([], [], color=_rgb(render._SPOKE_SUPPRESSED), lw=2, label="on, suppressed"),
        )
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def figure_to_array(fig) -> np.ndarray:
    """Render a figure to uint8 ``[H, W, 3]`` and close it."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
