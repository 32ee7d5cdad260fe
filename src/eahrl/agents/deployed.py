"""A trained agent that acts from observations: the face for a user's own loop or simulator.

    env = gymnasium.make("eahrl/SarDelivery-v0", scenario="E1", onboard=True)
    agent = load_agent("eahrl", scenario="E1")
    obs, _ = env.reset(seed=0)
    agent.reset()
    while True:
        obs, reward, terminated, truncated, _ = env.step(agent.act(obs))
        if terminated or truncated:
            break

:class:`Agent` acts on the env's ``onboard`` observation (:mod:`eahrl.sim.onboard`: the
drone's own state, the mission's map and the forecast wind), not on the simulator's state, so
anything that can fill that vector can fly it. Its memory between steps (for a hierarchical
agent: the option in flight, its goal and budget) is the **policy state**. :meth:`Agent.act`
keeps it inside, and :meth:`Agent.reset` clears it for the next mission. The pure pair
:meth:`Agent.initial_state` and :meth:`Agent.step` pass it explicitly instead, for a caller that
keeps its own (or steps many missions at once with ``jax.vmap``).

The actions are those of ``eahrl evaluate`` on the same missions: the same policy functions
run on a state rebuilt exactly from the observation; only the programs differ (one mission
per call here, missions vmapped in one scan there), which can round a flight differently
after many steps (``tests/test_agent_api.py`` measures it).

The agent needs the scenario it flies, because its decisions read the airframe, the pack and
the area (a hierarchical agent's B_est). Deterministic: no random number is drawn.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from eahrl.agents.loading import load_pretrained, load_run_policy, resolve_pretrained
from eahrl.policies import Policy
from eahrl.sim.onboard import ONBOARD_SIZE, state_from_onboard
from eahrl.sim.scenarios import Scenario, load_scenario
from eahrl.sim.types import EnvParams

ONBOARD_KEY = "onboard"
_NEEDS_ONBOARD = (
    "the observation has no 'onboard' entry: make the env with onboard=True "
    "(gymnasium.make('eahrl/SarDelivery-v0', onboard=True)), or pass the onboard vector")


def onboard_of(observation) -> np.ndarray:
    """The onboard vector of a Gymnasium observation (a dict with ``onboard``) or the vector
    itself; a one-line ValueError otherwise."""
    if isinstance(observation, dict):
        if ONBOARD_KEY not in observation:
            raise ValueError(_NEEDS_ONBOARD)
        observation = observation[ONBOARD_KEY]
    vector = np.asarray(observation, dtype=np.float32)
    if vector.shape != (ONBOARD_SIZE,):
        raise ValueError(f"onboard observation: expected shape ({ONBOARD_SIZE},), got "
                         f"{vector.shape}")
    if not np.isfinite(vector).all():
        raise ValueError("onboard observation: every entry must be finite")
    return vector


@dataclass
class Agent:
    """A trained policy over onboard observations (see the module docstring).

    Attributes:
        name: the agent's name (its folder's, or the run's algorithm).
        policy: the :class:`~eahrl.policies.Policy` it wraps.
        params: the scenario's parameters its decisions read.
        config: the agent's ``config.json`` (empty for a training run).
    """

    name: str
    policy: Policy
    params: EnvParams
    config: dict

    def __post_init__(self):
        init, act = _programs(self.policy)
        self._init: Callable = init
        self._act: Callable = act
        self._state: Any = None

    def initial_state(self, observation) -> Any:
        """The policy state at the start of a mission, from its first observation (pure)."""
        return self._init(self.policy.weights, state_from_onboard(onboard_of(observation)),
                          self.params)

    def step(self, policy_state, observation) -> tuple[np.ndarray, Any]:
        """``(action, next policy state)`` for one observation (pure: ``policy_state`` is
        not changed)."""
        action, policy_state = self._act(self.policy.weights, policy_state,
                                         state_from_onboard(onboard_of(observation)),
                                         self.params)
        return np.asarray(action), policy_state

    def reset(self) -> None:
        """Forget the mission in flight: the next :meth:`act` starts a new one."""
        self._state = None

    def act(self, observation) -> np.ndarray:
        """The action (shape (2,), in [-1, 1]) for ``observation``, the policy state kept
        inside (the first call after :meth:`reset` starts the mission)."""
        if self._state is None:
            self._state = self.initial_state(observation)
        action, self._state = self.step(self._state, observation)
        return action

    @property
    def policy_state(self) -> Any:
        """The policy state kept inside (None before the first :meth:`act`)."""
        return self._state


def keyless_pair(policy: Policy) -> tuple[Callable, Callable]:
    """A deterministic policy's ``init(weights, state, params)`` and ``act(weights,
    policy_state, state, params)``, with the key it never draws from fixed (a concrete array,
    so a trace of them holds no random primitive), ``weights`` None for a policy without."""
    if policy.pure is not None:
        init, act = policy.pure
    else:
        init = lambda weights, *args: policy.init(*args)  # noqa: E731
        act = lambda weights, *args: policy.act(*args)  # noqa: E731
    key = jax.random.PRNGKey(0)
    return (lambda w, state, params: init(w, key, state, params),
            lambda w, ps, state, params: act(w, key, ps, state, params))


def _programs(policy: Policy):
    """Jitted ``init(weights, state, params)`` and ``act(weights, ps, state, params)``."""
    init, act = keyless_pair(policy)
    return jax.jit(init), jax.jit(act)


def fly_episode(env, act: Callable, seed: int) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """One mission of ``env`` (made with ``onboard=True``) flown by ``act(observation) ->
    action`` from ``reset(seed=seed)``: the onboard rows it acted on, its actions, the return
    and the last step's info. Call the agent's ``reset`` first."""
    obs, _ = env.reset(seed=seed)
    rows, actions, total = [], [], 0.0
    while True:
        action = act(obs)
        rows.append(onboard_of(obs))
        actions.append(np.asarray(action))
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if terminated or truncated:
            return np.array(rows), np.array(actions), total, info


def load_agent(name_or_dir: str | Path, scenario: str | Scenario = "train",
               fly_with: tuple[str, ...] = ()) -> Agent:
    """A trained agent over onboard observations.

    Args:
        name_or_dir: a shipped agent's name (``eahrl``, ``eahrl-governor``), an exported
            agent's name or folder (``eahrl export-agent``), or a training run directory
            (``eahrl train --out``; its first seed).
        scenario: the scenario it flies (a preset name, a ``.toml`` file or a
            :class:`~eahrl.sim.scenarios.Scenario`): the same one the env is made with.
        fly_with: flight settings other than the agent's own (``FIELD=VALUE``).
    """
    scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    path = Path(name_or_dir)
    is_run = (path / "config.json").is_file() and not (path / "params.msgpack").is_file()
    if is_run:
        if fly_with:
            raise ValueError("fly_with: applies to an exported agent; export the run first "
                             "(eahrl export-agent --checkpoint RUN --fly-with ...)")
        policy, info = load_run_policy(path)
        return Agent(name=policy.name, policy=policy, params=scenario.to_params(), config={})
    folder = resolve_pretrained(name_or_dir)
    policy, config = load_pretrained(folder, fly_with=tuple(fly_with))
    return Agent(name=config["name"], policy=policy, params=scenario.to_params(),
                 config=config)
