"""Pictures of the two plates, bent and twisted, for ``render()``.

An oblique view of the wing: span to the right, chord into the picture, the
vertical deflection up. Each plate is drawn at its true angles (the paper's
positions, eq. 10, extended to the whole plate), with a ghost of the
undeflected wing, the applied torques as bars and the flow speed and time
written on the picture. Drawn with matplotlib's object API on an Agg canvas.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flutter_env.model import DOF_NAMES
from flutter_env.params import WingParams

__all__ = ["WingRenderer"]

# oblique projection: chord direction x drawn up and to the right
_OBLIQUE = (0.45 * math.cos(math.radians(35)), 0.45 * math.sin(math.radians(35)))


def _plate_corners(params: WingParams, angles: np.ndarray, outer: bool) -> np.ndarray:
    """(4, 3) corners (x chord, y span, z up) of a plate, eq. (10) for every plate point."""
    phi1, phi2, th1, th2 = angles
    xs = (-params.a, params.b, params.b, -params.a)
    if not outer:
        ys = (0.0, 0.0, 1.0, 1.0)
        return np.array(
            [
                (x * math.cos(th1), y * math.cos(phi1), x * math.sin(th1) + y * math.sin(phi1))
                for x, y in zip(xs, ys, strict=True)
            ]
        )
    ys = (0.0, 0.0, params.l, params.l)
    return np.array(
        [
            (
                x * math.cos(th2),
                math.cos(phi1) + y * math.cos(phi2),
                x * math.sin(th2) + math.sin(phi1) + y * math.sin(phi2),
            )
            for x, y in zip(xs, ys, strict=True)
        ]
    )


def _project(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p[:, 1] + _OBLIQUE[0] * p[:, 0], p[:, 2] + _OBLIQUE[1] * p[:, 0]])


class WingRenderer:
    """Draws frames; keeps one figure for speed. Not pickled with the environment."""

    def __init__(
        self, params: WingParams, actuated: tuple[str, ...], max_torque: np.ndarray, size: tuple[int, int] = (640, 400)
    ) -> None:
        self.params = params
        self.actuated = actuated
        self.max_torque = np.asarray(max_torque, dtype=float)
        self.size = size
        self._fig: Any = None
        self._window: Any = None
        self._clock: Any = None

    def _figure(self) -> Any:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        fig = Figure(figsize=(self.size[0] / dpi, self.size[1] / dpi), dpi=dpi)
        FigureCanvasAgg(fig)
        return fig

    def draw(self, fig: Any, state: np.ndarray, u: float, t: float, torque: np.ndarray | None) -> None:
        fig.clear()
        ax = fig.add_axes((0.02, 0.05, 0.70, 0.85))
        bars = fig.add_axes((0.78, 0.12, 0.2, 0.7))
        span = 1.0 + self.params.l
        angles = np.asarray(state[:4], dtype=float)
        for outer, color in ((False, "tab:blue"), (True, "tab:orange")):
            rest = _project(_plate_corners(self.params, np.zeros(4), outer))
            ax.fill(rest[:, 0], rest[:, 1], facecolor="none", edgecolor="0.7", ls="--", lw=1)
            now = _project(_plate_corners(self.params, angles, outer))
            ax.fill(now[:, 0], now[:, 1], facecolor=color, edgecolor="k", alpha=0.75, lw=1.2)
        ax.annotate(
            "",
            xy=(-0.05, -0.55 * span),
            xytext=(-0.05 - 0.35, -0.55 * span - 0.2),
            arrowprops={"arrowstyle": "->", "color": "0.4"},
        )
        ax.text(-0.45, -0.55 * span + 0.02, "flow", color="0.4", fontsize=8)
        ax.set_xlim(-0.5, span + 0.3)
        ax.set_ylim(-0.65 * span, 0.65 * span)
        ax.set_aspect("equal")
        ax.axis("off")
        deg = np.degrees(angles)
        ax.set_title(
            f"u = {u:.3f}    t = {t:6.1f}    "
            + "  ".join(f"{n} {d:+5.1f}°" for n, d in zip(DOF_NAMES, deg, strict=True)),
            fontsize=8,
            loc="left",
        )
        frac = np.zeros(len(self.actuated)) if torque is None else np.asarray(torque) / self.max_torque
        bars.barh(range(len(self.actuated)), frac, color="tab:red")
        bars.set_yticks(range(len(self.actuated)), [f"τ {n}" for n in self.actuated], fontsize=8)
        bars.set_xlim(-1, 1)
        bars.axvline(0, color="k", lw=0.8)
        bars.set_title("torque / max", fontsize=8)
        bars.tick_params(labelsize=7)

    def rgb_array(self, state: np.ndarray, u: float, t: float, torque: np.ndarray | None) -> np.ndarray:
        """An (H, W, 3) uint8 frame."""
        if self._fig is None:
            self._fig = self._figure()
        self.draw(self._fig, state, u, t, torque)
        canvas = self._fig.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def human(self, state: np.ndarray, u: float, t: float, torque: np.ndarray | None, fps: float) -> None:
        """Show the frame in a pygame window, as Gymnasium's classic-control environments do."""
        from flutter_env.errors import require

        require("pygame", "render")
        import os

        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        frame = self.rgb_array(state, u, t, torque)
        if self._window is None:
            pygame.display.init()
            pygame.display.set_caption("TwoPlateWing-v0")
            self._window = pygame.display.set_mode(frame.shape[1::-1])
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(frame.swapaxes(0, 1))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(fps)

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
        self._window = None
        self._fig = None
