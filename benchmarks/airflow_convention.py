"""How the M100 anemometer's columns are to be read: the checks behind the schema's convention.

    python benchmarks/airflow_convention.py [--data data/m100] [--out FILE]

Prints JSON (and writes it to ``--out``). On 1 s steps of each flight's cruise:

* ``opposite_legs``: for each pair of cruise legs flown in opposite directions, the tailwind
  along the first leg worked out from the airflow **magnitudes** alone (with ground speeds
  g1, g2 and airflow magnitudes A1, A2 of the legs, a wind with components u along the first
  leg and c across satisfies A1^2 = (g1 - u)^2 + c^2 and A2^2 = (g2 + u)^2 + c^2), beside the
  tailwind from the airflow **vectors** read two ways: the angle as where the air comes from
  (the airspeed vector is speed * (sin, cos) of it, the wind is ground velocity less that) or
  as where it goes (the wind is ground velocity plus it). The magnitudes say nothing about the
  angle, so where they agree in sign and size with one reading, that reading is the sensor's.
* ``steadiness``: the spread (std of the east plus std of the north component, m/s) of the
  per-step wind over the cruise under each reading, beside the spread of the ground velocity
  itself; under the "from" reading with the airflow shifted in time (a sensor lag) or rotated
  (a magnetic declination); and with the angle read relative to the vehicle's nose (its
  compass heading from the attitude added, with the best of every 5 deg offset and either
  sense): the wind changes far less over a flight than the vehicle's velocity does, so the
  right reading gives the steadiest wind.
* ``scattered_angle_share``: the share of cruise seconds whose mean airflow vector is under 0.9
  of their mean airflow magnitude (the angle readings of that second scatter).
* ``twist_frame``: the median angle between the ``twist_linear_x/y`` velocity and the GNSS
  track (differentiated positions), as logged and rotated by the attitude's yaw (from the
  ``orientation_*`` quaternion): which frame the logged velocity is in.

Nothing here is fitted on power; the speeds in the power model use only the airflow's magnitude.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def legs(r, ground: np.ndarray, cruise: np.ndarray) -> list[slice]:
    """Contiguous cruise steps above 2 m/s whose track stays within 25 deg of the first."""
    speed = np.hypot(ground[:, 0], ground[:, 1])
    track = np.degrees(np.arctan2(ground[:, 0], ground[:, 1]))
    out, i, n = [], 0, len(speed)
    while i < n:
        if not (cruise[i] and speed[i] > 2.0):
            i += 1
            continue
        j = i
        while (j + 1 < n and cruise[j + 1] and speed[j + 1] > 2.0
               and abs((track[j + 1] - track[i] + 180) % 360 - 180) < 25):
            j += 1
        if j - i >= 8:
            out.append(slice(i, j + 1))
        i = j + 1
    return out


def shifted(flight, lag_s: float = 0.0, rotate_deg: float = 0.0):
    """The flight with its airflow read ``lag_s`` later (as a vector) and rotated."""
    from dataclasses import replace

    a = np.radians(flight.airflow_angle)
    e, n = flight.airflow_speed * np.sin(a), flight.airflow_speed * np.cos(a)
    t = flight.time
    e, n = np.interp(t + lag_s, t, e), np.interp(t + lag_s, t, n)
    angle = (np.degrees(np.arctan2(e, n)) + rotate_deg) % 360.0
    return replace(flight, airflow_speed=np.hypot(e, n), airflow_angle=angle)


def spread(wind: np.ndarray) -> float:
    return float(wind[:, 0].std() + wind[:, 1].std())


def m100_columns(data: str, cols: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Raw columns of every flight, its phase files joined in time order."""
    from eahrl.telemetry.adapters import read_table

    frames: dict[str, list] = {}
    for name in ("takeoff", "cruise", "landing"):
        t = read_table(Path(data) / f"telemetry_{name}.csv", ["time", "flight", *cols])
        for fid in np.unique(t["flight"]):
            m = t["flight"] == fid
            frames.setdefault(f"{fid:g}", []).append({k: v[m] for k, v in t.items()})
    out = {}
    for fid, parts in frames.items():
        parts.sort(key=lambda p: p["time"][0])
        out[fid] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return out


def step_means(f, r):
    """Mean of a per-row quantity of ``f`` over each 1 s step of its resampled ``r``."""
    edges = r.time - 0.5
    idx = np.clip(np.searchsorted(edges, f.time, side="right") - 1, 0, len(r) - 1)
    count = np.maximum(np.bincount(idx, minlength=len(r)), 1)
    return lambda v: np.bincount(idx, weights=v, minlength=len(r)) / count


def yaw_of(c: dict[str, np.ndarray]) -> np.ndarray:
    """Yaw (rad) of the attitude quaternion, counter-clockwise."""
    x, y, z, w = (c[f"orientation_{k}"] for k in "xyzw")
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/m100")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from dataclasses import replace

    from eahrl import io as eahrl_io
    from eahrl.telemetry import load_m100, resample
    from eahrl.telemetry.airflow import cruise_mask, ground_velocity

    flights = load_m100(args.data)
    raw = m100_columns(args.data, ["twist_linear_x", "twist_linear_y",
                                   *(f"orientation_{k}" for k in "xyzw")])
    pairs, steadiness, scattered = [], {}, {}
    for f in flights:
        r = resample(f, 1.0)
        g, air, cruise = ground_velocity(r), r.airspeed_vector, cruise_mask(r)
        row = {"ground velocity": spread(g[cruise]), "from": spread((g - air)[cruise]),
               "to": spread((g + air)[cruise])}
        heading = -np.degrees(yaw_of(raw[f.flight_id]))  # compass heading of the nose
        body = []
        for sense in (1, -1):
            for offset in range(0, 360, 5):
                s = resample(replace(f, airflow_angle=f.airflow_angle + sense * heading
                                     + offset), 1.0)
                body.append((spread((g - s.airspeed_vector)[cruise]), sense, offset))
        best = min(body)
        row["nose-relative, best offset"] = best[0]
        row["nose-relative offset deg"] = best[2] * best[1]
        for lag in (-1.0, -0.5, 0.5, 1.0):
            s = resample(shifted(f, lag), 1.0)
            row[f"from, lag {lag:+g} s"] = spread((g - s.airspeed_vector)[cruise])
        for rot in (-10.0, -5.0, 5.0, 10.0):
            s = resample(shifted(f, 0.0, rot), 1.0)
            row[f"from, rotated {rot:+g} deg"] = spread((g - s.airspeed_vector)[cruise])
        steadiness[f.flight_id] = row
        magnitude = step_means(f, r)(f.airflow_speed)
        ratio = r.airflow_speed / np.maximum(magnitude, 1e-9)
        scattered[f.flight_id] = float(np.mean(ratio[cruise] < 0.9))
        found = legs(r, g, cruise)
        for p, a in enumerate(found):
            for q in range(p + 1, len(found)):
                b = found[q]
                g1, g2 = g[a].mean(0), g[b].mean(0)
                if g1 @ g2 / np.linalg.norm(g1) / np.linalg.norm(g2) > -0.95:
                    continue
                e = g1 / np.linalg.norm(g1)
                n1, n2 = np.linalg.norm(g1), np.linalg.norm(g2)
                m1 = float(np.sqrt(np.mean(r.airflow_speed[a] ** 2)))
                m2 = float(np.sqrt(np.mean(r.airflow_speed[b] ** 2)))
                u = (m2**2 - m1**2 - n2**2 + n1**2) / (2 * (n1 + n2))
                w_from = 0.5 * ((g1 - air[a].mean(0)) + (g2 - air[b].mean(0)))
                w_to = 0.5 * ((g1 + air[a].mean(0)) + (g2 + air[b].mean(0)))
                pairs.append({
                    "flight": f.flight_id,
                    "legs_s": [a.stop - a.start, b.stop - b.start],
                    "track_deg": [float(np.degrees(np.arctan2(v[0], v[1])) % 360)
                                  for v in (g1, g2)],
                    "ground_speed_mps": [float(n1), float(n2)],
                    "airflow_mps": [m1, m2],
                    "tailwind_from_magnitudes_mps": float(u),
                    "tailwind_angle_as_from_mps": float(w_from @ e),
                    "tailwind_angle_as_to_mps": float(w_to @ e),
                })
    twist = {}
    for f in flights:
        c = raw[f.flight_id]
        yaw = yaw_of(c)
        bx, by = c["twist_linear_x"], c["twist_linear_y"]
        rot = np.stack([np.cos(yaw) * bx - np.sin(yaw) * by, np.sin(yaw) * bx + np.cos(yaw) * by])
        r = resample(f, 1.0)
        g = ground_velocity(r)
        mean = step_means(f, r)
        moving = np.hypot(g[:, 0], g[:, 1]) > 2.0
        track = np.arctan2(g[:, 1], g[:, 0])[moving]
        out = {}
        for label, (vx, vy) in (("as logged", (bx, by)), ("rotated by yaw", rot)):
            d = np.angle(np.exp(1j * (np.arctan2(mean(vy), mean(vx))[moving] - track)))
            out[label] = float(np.degrees(np.median(np.abs(d))))
        twist[f.flight_id] = out
    doc = {
        "opposite_legs": pairs,
        "steadiness_mps": steadiness,
        "scattered_angle_share": scattered,
        "twist_frame_median_angle_to_track_deg": twist,
        "command": "python benchmarks/airflow_convention.py"
        + (f" --data {args.data}" if args.data != "data/m100" else "")
        + (f" --out {args.out}" if args.out else ""),
    }
    print(json.dumps(doc, indent=2))
    if args.out:
        eahrl_io.write_json(args.out, doc)


if __name__ == "__main__":
    main()
