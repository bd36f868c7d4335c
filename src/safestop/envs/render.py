"""``render_mode="rgb_array"``: the time-space diagram of the episode so far, as an RGB array."""

from __future__ import annotations

import numpy as np

from safestop.envs.episode import Episode
from safestop.errors import FieldError

__all__ = ["RENDER_MODES", "check_render_mode", "time_space_rgb"]

RENDER_MODES = ["rgb_array"]


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` if it is None or ``"rgb_array"``, else a :class:`FieldError` naming ``render_mode``."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise FieldError("render_mode", f"must be None or 'rgb_array' (the time-space diagram so far), "
                                        f"got {render_mode!r}")
    return render_mode


def time_space_rgb(episode: Episode, bus: int | None = None, size_px: tuple[int, int] = (640, 360)) -> np.ndarray:
    """Every bus's loop position against time, the stops as lines (``bus`` thicker), as ``(h, w, 3)`` uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    model = episode.model
    t, buses, position = (np.asarray(a) for a in episode.recording.positions_so_far())
    fig = Figure(figsize=(size_px[0] / 80, size_px[1] / 80), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for theta in model.theta:
        ax.axhline(theta, color="0.85", linewidth=0.8)
    loop = model.loop_m
    for h in range(model.n_buses):
        keep = buses == h
        if not keep.any():
            continue
        pos = position[keep] % loop
        times = t[keep].astype(float)
        pos = pos.astype(float)
        pos[1:][np.diff(pos) < 0] = np.nan  # break the line where the bus wraps round the loop
        ax.plot(times, pos, linewidth=2.2 if h == bus else 1.0, label=f"bus {h}" if h == bus else None)
    ax.set_xlim(0, max(episode.config.duration_s, 1))
    ax.set_ylim(0, loop)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position on the loop (m)")
    ax.set_title(f"{model.scenario.name}, seed {episode.seed}, t = {episode.t_s} s")
    canvas.draw()  # type: ignore[no-untyped-call]  # matplotlib's Agg canvas is untyped
    rgba = np.asarray(canvas.buffer_rgba())  # type: ignore[no-untyped-call]  # as draw()
    return np.ascontiguousarray(rgba[..., :3])
