"""Pictures of the drone: pygame frames for ``render()`` and a matplotlib trajectory plot."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence

import numpy as np

from .config import Quad2DConfig

__all__ = ["FrameRenderer", "plot_trajectory"]


_WARNED_HEADLESS = False


def _headless_fallback() -> None:
    """Without a display, say so once per process and draw into SDL's dummy driver instead of failing."""
    global _WARNED_HEADLESS
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("SDL_VIDEODRIVER"):
        return
    os.environ["SDL_VIDEODRIVER"] = "dummy"
    if not _WARNED_HEADLESS:
        _WARNED_HEADLESS = True
        warnings.warn(
            "render_mode='human' but there is no display (DISPLAY is unset): frames go to SDL's dummy "
            "driver and nothing is shown; use render_mode='rgb_array' to get the frames",
            RuntimeWarning,
            stacklevel=3,
        )


class FrameRenderer:
    """Draws the drone, its path and the target; ``human=True`` shows the frame in a window."""

    size = 600

    def __init__(self, config: Quad2DConfig, human: bool = False, fps: int = 50) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - pygame is a declared dependency
            raise ImportError("rendering needs pygame: pip install pygame") from exc
        self._pg = pygame
        self.config = config
        self.human = human
        self.fps = fps
        # The view spans the flight box around the target.
        self.half_width = max(config.flight_box) * 0.5
        # Only the display: pygame.init() would also open the audio device (ALSA noise on servers).
        if human:
            _headless_fallback()
            pygame.display.init()
            self.window = pygame.display.set_mode((self.size, self.size))
            pygame.display.set_caption("Quad2DTarget-v0")
            self.clock = pygame.time.Clock()
        self.surface = pygame.Surface((self.size, self.size))

    def _px(self, x: float, z: float, target: np.ndarray) -> tuple[int, int]:
        scale = self.size / (2 * self.half_width)
        return (
            int(round((x - target[0]) * scale + self.size / 2)),
            int(round(self.size / 2 - (z - target[1]) * scale)),
        )

    def draw(
        self,
        state: np.ndarray,
        target: np.ndarray,
        throttles: np.ndarray,
        trail: Sequence[tuple[float, float]],
        t: float,
    ):
        pg = self._pg
        surf = self.surface
        surf.fill((250, 250, 250))
        scale = self.size / (2 * self.half_width)
        # grid every 5 m
        for k in range(-int(self.half_width), int(self.half_width) + 1, 5):
            a = self._px(target[0] + k, target[1] - self.half_width, target)
            b = self._px(target[0] + k, target[1] + self.half_width, target)
            pg.draw.line(surf, (225, 225, 225), a, b)
            a = self._px(target[0] - self.half_width, target[1] + k, target)
            b = self._px(target[0] + self.half_width, target[1] + k, target)
            pg.draw.line(surf, (225, 225, 225), a, b)
        tx, tz = self._px(target[0], target[1], target)
        pg.draw.circle(surf, (40, 160, 40), (tx, tz), max(3, int(self.config.arrival_radius * scale)), 2)
        pg.draw.line(surf, (40, 160, 40), (tx - 8, tz), (tx + 8, tz))
        pg.draw.line(surf, (40, 160, 40), (tx, tz - 8), (tx, tz + 8))
        if len(trail) > 1:
            pg.draw.lines(surf, (120, 150, 220), False, [self._px(x, z, target) for x, z in trail], 2)
        # Body: a bar of the arm length (drawn 15x larger so it is visible), rotors at both ends.
        x, z, theta = float(state[0]), float(state[1]), float(state[4])
        half = 15 * self.config.params.arm_length
        c, s = math.cos(theta), math.sin(theta)
        left = (x - half * c, z + half * s)
        right = (x + half * c, z - half * s)
        pl, pr = self._px(*left, target), self._px(*right, target)
        pg.draw.line(surf, (30, 30, 30), pl, pr, 4)
        for (px, pz), u in zip((pl, pr), throttles):
            pg.draw.circle(surf, (200, 60, 60), (px, pz), 5)
            # Thrust arrows along the body's up axis, length by throttle.
            n = 10 + 40 * float(np.clip(u, 0.0, 1.0))
            tip = (int(px - n * s), int(pz - n * c))
            pg.draw.line(surf, (200, 60, 60), (px, pz), tip, 2)
        if self.human:
            self.window.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(surf)), (1, 0, 2)).copy()

    def close(self) -> None:
        if self.human:
            self._pg.display.quit()


def plot_trajectory(
    t: np.ndarray,
    states: np.ndarray,
    controls: np.ndarray | None = None,
    target: Sequence[float] = (0.0, 0.0),
    label: str | None = None,
    axes=None,
    path: str | os.PathLike | None = None,
):
    """Plot a flight: position path (x-z), pitch against time, both throttles against time.

    Args:
        t: times, ``(T,)`` s.
        states: absolute states, ``(T, 6)``.
        controls: throttles ``(T, 2)`` or ``(T - 1, 2)`` (one per step, drawn as steps), optional.
        target: target position.
        label: legend label, so several flights can share ``axes``.
        axes: three matplotlib axes to draw into; a new figure when None.
        path: save the figure there when given.

    Returns the figure.
    """
    import matplotlib

    if axes is None and os.environ.get("DISPLAY") is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(t, dtype=float)
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 6 or len(states) != len(t):
        raise ValueError(f"states must have shape (len(t), 6) = ({len(t)}, 6), got {states.shape}")
    if axes is None:
        fig = plt.figure(figsize=(11, 4.5), constrained_layout=True)
        grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1))
        axes = (fig.add_subplot(grid[:, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1]))
        axes[0].plot(*target, "g+", ms=14, mew=2, label="target")
    fig = axes[0].figure
    ax_path, ax_pitch, ax_u = axes
    (line,) = ax_path.plot(states[:, 0], states[:, 1], label=label)
    ax_path.plot(states[0, 0], states[0, 1], "o", color=line.get_color())
    ax_path.set(xlabel="x [m]", ylabel="z [m]", title="path", aspect="equal")
    ax_pitch.plot(t, np.degrees(states[:, 4]), color=line.get_color(), label=label)
    ax_pitch.set(ylabel="pitch theta [deg]")
    if controls is not None:
        controls = np.asarray(controls, dtype=float)
        if controls.shape not in ((len(t), 2), (len(t) - 1, 2)):
            raise ValueError(f"controls must have shape ({len(t)} or {len(t) - 1}, 2), got {controls.shape}")
        tc = t[: len(controls)]
        ax_u.step(tc, controls[:, 0], where="post", color=line.get_color(), label=f"u1 {label or ''}".strip())
        ax_u.step(tc, controls[:, 1], where="post", color=line.get_color(), ls="--", label=f"u2 {label or ''}".strip())
        ax_u.set_ylim(-0.05, 1.05)
        ax_u.legend(loc="best", fontsize=8)
    ax_u.set(xlabel="t [s]", ylabel="throttle")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if label is not None:
        ax_path.legend(loc="best", fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
