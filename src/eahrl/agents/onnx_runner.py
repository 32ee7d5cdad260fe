"""Fly an eahrl agent exported to ONNX, with NumPy and onnxruntime only (no JAX, no eahrl).

``eahrl export-agent --format onnx`` copies this file into the export folder as
``run_agent.py``. In Python::

    from run_agent import OnnxAgent
    agent = OnnxAgent("eahrl-onnx")
    agent.reset()                      # at the start of each mission
    action = agent.act(onboard)        # onboard: float32 vector, the layout in agent.json

``onboard`` is what the drone's computer knows of its mission (the ``onboard`` entry of the
Gymnasium env made with ``onboard=True``; ``agent.json`` lists its fields, shapes and units).
The agent keeps its policy state (the option in flight) between calls; :meth:`OnnxAgent.reset`
clears it. :meth:`OnnxAgent.initial_state` and :meth:`OnnxAgent.step` pass it explicitly.

From the shell, replay recorded observations (an ``.npz`` with ``onboard`` of shape
[steps, size], the steps of one mission in order) and write the actions; with ``--check``, the
file's own ``actions`` are compared within ``--atol``, and the exit status says whether every
step matched::

    python run_agent.py eahrl-onnx mission.npz --out actions.npy
    python run_agent.py eahrl-onnx mission.npz --check --atol 1e-4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

FORMAT = "eahrl-onnx/1"


class OnnxAgent:
    """The two graphs of an export folder (``init.onnx``, ``act.onnx``) as one agent."""

    def __init__(self, folder: str | Path):
        import onnxruntime as ort

        folder = Path(folder)
        meta_path = folder / "agent.json"
        try:
            self.meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{meta_path}: unreadable ({type(exc).__name__})") from None
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{meta_path}: not an eahrl ONNX export")
        options = ort.SessionOptions()
        options.log_severity_level = 3  # the converter's unused constants are not news
        self._init = ort.InferenceSession(str(folder / "init.onnx"), options,
                                          providers=["CPUExecutionProvider"])
        self._act = ort.InferenceSession(str(folder / "act.onnx"), options,
                                         providers=["CPUExecutionProvider"])
        self.onboard_size = int(self.meta["onboard_size"])
        self._state_names = [s["name"] for s in self.meta["state"]]
        self._state: list[np.ndarray] | None = None

    def _onboard(self, onboard) -> np.ndarray:
        vector = np.asarray(onboard, dtype=np.float32)
        if vector.shape != (self.onboard_size,):
            raise ValueError(f"onboard: expected shape ({self.onboard_size},), got "
                             f"{vector.shape}")
        if not np.isfinite(vector).all():
            raise ValueError("onboard: every entry must be finite")
        return vector

    def initial_state(self, onboard) -> list[np.ndarray]:
        """The policy state at the start of a mission, from its first observation."""
        return self._init.run(None, {"onboard": self._onboard(onboard)})

    def step(self, state: list[np.ndarray], onboard) -> tuple[np.ndarray, list[np.ndarray]]:
        """``(action, next state)`` for one observation; ``state`` is not changed."""
        feeds = {"onboard": self._onboard(onboard)}
        feeds.update(zip(self._state_names, state, strict=True))
        action, *state = self._act.run(None, feeds)
        return action, state

    def reset(self) -> None:
        """Forget the mission in flight."""
        self._state = None

    def act(self, onboard) -> np.ndarray:
        """The action (speed and heading commands in [-1, 1]) for one observation."""
        if self._state is None:
            self._state = self.initial_state(onboard)
        action, self._state = self.step(self._state, onboard)
        return action


def replay(agent: OnnxAgent, onboard: np.ndarray) -> np.ndarray:
    """The actions for a mission's observations, in order ([steps, 2])."""
    agent.reset()
    return np.stack([agent.act(row) for row in onboard])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", help="the export folder (agent.json, init.onnx, act.onnx)")
    parser.add_argument("observations", help=".npz with 'onboard' [steps, size]")
    parser.add_argument("--out", help="write the actions here (.npy)")
    parser.add_argument("--check", action="store_true",
                        help="compare with the file's 'actions' and fail on a difference")
    parser.add_argument("--atol", type=float, default=1e-4, help="tolerance of --check")
    args = parser.parse_args(argv)
    try:
        agent = OnnxAgent(args.folder)
        with np.load(args.observations) as data:
            onboard = data["onboard"]
            expected = data["actions"] if args.check else None
    except (ValueError, OSError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    actions = replay(agent, onboard)
    if args.out:
        np.save(args.out, actions)
    if expected is None:
        print(f"{len(actions)} actions")
        return 0
    worst = float(np.max(np.abs(actions - expected)))
    ok = actions.shape == expected.shape and worst <= args.atol
    print(json.dumps({"steps": len(actions), "max_abs_difference": worst,
                      "atol": args.atol, "match": bool(ok)}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
