"""Figures of a mission: the map with the flown path coloured by battery, and the battery curve.

Matplotlib's Agg backend is selected so figures render headless (CI, servers, gym's
``rgb_array``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Patch  # noqa: E402

from eahrl.io import atomic_path  # noqa: E402

PATH_COLOUR_AT = 0.75
"""Where on the battery colour map the legend's sample of the flown path is drawn."""


def draw_map(ax, state, params, path_xy=None, battery_frac=None, waypoints=None, title=None,
             waypoints_label="planned path", legend=False):
    """Obstacles (with safety zones), targets, station and the flown path on one axis.

    ``state`` is an unbatched EnvState (host or device arrays); ``path_xy`` an [T, 2] array of
    positions, ``battery_frac`` its [T] battery fraction used for the path colour;
    ``waypoints`` the dotted line, named ``waypoints_label`` in the legend. With ``legend``,
    a key of what is drawn goes below the axis, outside the map.
    """
    area = float(params.area_m)
    r = float(params.obstacle_radius_m)
    zone = r + float(params.safety_margin) * r
    obstacles = np.asarray(state.obstacles)[np.asarray(state.obstacle_mask)]
    for c in obstacles:
        ax.add_patch(Circle(c, zone, color="tab:orange", alpha=0.2, lw=0))
        ax.add_patch(Circle(c, r, color="dimgray"))
    targets = np.asarray(state.targets)[np.asarray(state.target_mask)]
    served = np.asarray(state.served)[np.asarray(state.target_mask)]
    payloads = np.asarray(state.payloads_kg)[np.asarray(state.target_mask)] * 1000
    for i, (t, done, p) in enumerate(zip(targets, served, payloads, strict=True)):
        ax.plot(*t, marker="*", ms=14, color="tab:green" if done else "tab:red",
                mec="k", zorder=5)
        ax.annotate(f"T{i} {p:.0f} g", t, textcoords="offset points", xytext=(6, 6), fontsize=8)
    station = np.asarray(state.station)
    ax.plot(*station, marker="s", ms=11, color="tab:blue", mec="k", zorder=5)
    ax.annotate("station", station, textcoords="offset points", xytext=(6, -12), fontsize=8)
    windy = bool(params.wind.enabled)
    if windy:
        _draw_wind(ax, np.asarray(state.wind_steady), float(params.wind.gust_std_mps), area)
    has_waypoints = waypoints is not None and len(waypoints) > 0
    if has_waypoints:
        wp = np.asarray(waypoints)
        ax.plot(wp[:, 0], wp[:, 1], ":", color="k", lw=0.8)
    has_path = path_xy is not None and len(path_xy) > 1
    if has_path:
        xy = np.asarray(path_xy)
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        colour = np.asarray(battery_frac if battery_frac is not None else np.ones(len(xy)))[1:]
        lines = LineCollection(segments, cmap="viridis", norm=plt.Normalize(0, 1), lw=2.2)
        lines.set_array(colour)
        ax.add_collection(lines)
        ax.plot(*xy[-1], marker="X", ms=9, color="k", mec="w", zorder=6)
        plt.colorbar(lines, ax=ax, fraction=0.046, pad=0.04, label="battery (fraction)")
    ax.set_xlim(0, area)
    ax.set_ylim(0, area)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=10)
    if legend:
        handles = _legend_handles(has_path, has_waypoints, waypoints_label, len(obstacles) > 0,
                                  bool(served.any()), bool((~served).any()), windy)
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3,
                  fontsize=8, frameon=False, handlelength=2.2, columnspacing=1.2)


WIND_ARROWS = 6  # per side of the map
WIND_COLOUR = "tab:cyan"


def _draw_wind(ax, steady, gust_std: float, area: float) -> None:
    """The steady wind as a grid of arrows (length in proportion to the speed) and its
    figures in the corner: the field is uniform, so the arrows all agree."""
    speed = float(np.linalg.norm(steady))
    spacing = area / WIND_ARROWS
    grid = (np.arange(WIND_ARROWS) + 0.5) * spacing
    x, y = np.meshgrid(grid, grid)
    scale = 0.6 * spacing / max(speed, 1.0)  # metres of arrow per m/s
    u, v = steady * scale
    ax.quiver(x, y, np.full_like(x, u), np.full_like(y, v), angles="xy", scale_units="xy",
              scale=1.0, color=WIND_COLOUR, alpha=0.45, width=0.004, zorder=1)
    toward = np.degrees(np.arctan2(steady[1], steady[0])) % 360
    ax.text(0.01, 0.99, f"wind {speed:.1f} m/s toward {toward:.0f}°, gusts σ {gust_std:g} m/s",
            transform=ax.transAxes, va="top", fontsize=8, color="k",
            bbox=dict(boxstyle="round", fc="w", ec=WIND_COLOUR, alpha=0.8))


def _legend_handles(path, waypoints, waypoints_label, obstacles, served, unserved,
                    wind=False) -> list:
    """Stand-ins for what :func:`draw_map` drew, in the legend's order."""

    def marker(symbol, colour, label, size=10, edge="k"):
        return Line2D([], [], ls="", marker=symbol, ms=size, color=colour, mec=edge, label=label)

    handles = []
    if path:
        handles.append(Line2D([], [], color=plt.get_cmap("viridis")(PATH_COLOUR_AT), lw=2.2,
                              label="flown path (colour: battery)"))
        handles.append(marker("X", "k", "end of the flight", size=8, edge="w"))
    if waypoints:
        handles.append(Line2D([], [], ls=":", color="k", lw=0.8, label=waypoints_label))
    handles.append(marker("s", "tab:blue", "station (start)", size=8))
    if served:
        handles.append(marker("*", "tab:green", "survivor served", size=12))
    if unserved:
        handles.append(marker("*", "tab:red", "survivor not served", size=12))
    if wind:
        handles.append(Line2D([], [], color=WIND_COLOUR, lw=1.5, marker=">", ms=6,
                              label="steady wind"))
    if obstacles:
        handles.append(marker("o", "dimgray", "obstacle", size=9, edge="dimgray"))
        handles.append(Patch(color="tab:orange", alpha=0.2, lw=0, label="safety zone"))
    return handles


def mission_figure(state0, final_state, params, path_xy, battery_wh, time_s, waypoints=None,
                   title=None, waypoints_label="planned path"):
    """Two panels: the map (layout from ``state0``, served flags from ``final_state``) with
    its legend below, and the battery over mission time."""
    fig, (ax_map, ax_bat) = plt.subplots(1, 2, figsize=(12, 6.2), layout="constrained",
                                         gridspec_kw={"width_ratios": [1.25, 1]})
    capacity = float(params.battery_wh)
    battery_wh = np.asarray(battery_wh)
    layout = final_state if final_state is not None else state0
    draw_map(ax_map, layout, params, path_xy, battery_wh / capacity, waypoints, title,
             waypoints_label=waypoints_label, legend=True)
    ax_bat.plot(np.asarray(time_s), battery_wh, color="tab:blue")
    ax_bat.axhline(0.0, color="tab:red", lw=0.8)
    ax_bat.set_ylim(0, capacity * 1.05)
    ax_bat.set_xlabel("mission time (s)")
    ax_bat.set_ylabel("battery (Wh)")
    ax_bat.set_title(f"battery, capacity {capacity:g} Wh", fontsize=10)
    ax_bat.grid(alpha=0.3)
    return fig


def state_image(state, params) -> np.ndarray:
    """An RGB array of the current map, for gymnasium's ``rgb_array`` render mode."""
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    draw_map(ax, state, params)
    ax.plot(*np.asarray(state.position), marker="o", color="k", ms=6)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def save_figure(fig, path: str | Path) -> Path:
    """Write atomically: a half-written PNG never replaces a good one."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=120, format=Path(path).suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return Path(path)
