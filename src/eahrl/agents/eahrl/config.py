"""The proposed method's settings: one frozen dataclass, defaults from the paper (Table 2, 5.3).

Every field is reachable from the command line (``eahrl train --algo eahrl --set
horizon=10``, ``--set llc.learning_rate=1e-4``, ``--set rewards.r_l5=30``) and round-trips
through the run directory's ``config.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from eahrl.agents.rewards import HRLRewardConfig, check_rewards
from eahrl.agents.settings import check_ranges
from eahrl.battery.cruise_power import SOURCES
from eahrl.rl.sac import SACConfig


@dataclass(frozen=True)
class EAHRLConfig:
    """Hyperparameters of the proposed method. SAC defaults are the paper's Table 2."""

    llc: SACConfig = field(default_factory=lambda: SACConfig(learning_rate=3e-4))
    """LLC SAC (Table 2: lr 3e-4)."""
    hlc: SACConfig = field(default_factory=lambda: SACConfig(learning_rate=1e-4,
                                                             target_entropy_scale=0.3))
    """HLC SAC, both heads (Table 2: lr 1e-4). Its ``gamma`` is the per-step discount. The
    choice's entropy target is 0.3 ln(valid choices): the core's 0.98 ln(n) asks for a nearly
    uniform pick, under which its α grew through training (``losses/hlc_alpha`` in a run's
    metrics.csv)."""
    rewards: HRLRewardConfig = field(default_factory=HRLRewardConfig)
    """R_H*, R_L*, w1, w2 (agents/rewards.py)."""
    horizon: int = 20
    """T_c: LLC steps per option at most (paper 5.3); also the longest "episode" of the LLC's
    hindsight buffer, whose episodes are options."""
    energy_lambda: float = 10.0
    """λ of eq. 13, per Wh of predicted step energy (a step costs ~0.04-0.16 Wh)."""
    energy_price: str = "per_step"
    """per_step: λ prices the step's energy as eq. 13 reads, least at the minimum-power speed
    (~6 m/s), which the progress and time terms pull up; per_metre: per metre flown (scaled
    to a step at ``cruise_speed_mps``), least at the best-range speed. Without the governor,
    per_metre lets the LLC cruise faster than the best-range speed (docs/hrl.md), so the
    default is per_step."""
    path_estimate: str = "detour"
    """detour: B_est's leg length goes around the obstacles in the way, each disc on its own
    (:func:`eahrl.sim.geometry.disc_detour_length`); straight: the straight line."""
    governor: bool = False
    """The lidar speed governor between the LLC and the drone, in training and test
    (:mod:`eahrl.agents.eahrl.governor`; beyond the paper: the "+ governor" row)."""
    turn_cap: bool = False
    """With the governor: also never faster than the tightest turn onto the option's goal
    allows, so that a survivor inside the turning circle is not orbited
    (:func:`eahrl.agents.eahrl.governor.turn_speed`; beyond the paper)."""
    tour_lookahead: bool = False
    """Each candidate's row also carries the least energy of serving every survivor left
    with that candidate next, and its excess over the best candidate's
    (:mod:`eahrl.agents.eahrl.tour`; beyond the paper, whose HLC sees each candidate alone)."""
    tour_prune: float = 0.0
    """Above 0: the HLC chooses only among the targets whose tour energy to go
    (:mod:`eahrl.agents.eahrl.tour`) is within this fraction of the best choosable target's;
    the station stays choosable when feasible (beyond the paper; 0 is off)."""
    stall_guard: bool = False
    """A command that would keep the drone at rest while its mission goes on is replaced by
    one that turns it to a free ray toward the goal and moves it again
    (:mod:`eahrl.agents.eahrl.stall_guard`; beyond the paper)."""
    pad_approach: bool = False
    """An option to the station below the recharge charge flies straight onto the pad once
    within 30 m of it, in the obstacle-free disc the generator keeps around every station
    (:func:`eahrl.agents.eahrl.options.pad_approach`; beyond the paper)."""
    last_resort: bool = False
    """The endgame of the charge: when B_est says the charge left is just enough to reach the
    station (with a margin and ``last_resort_reserve``), the station is the only choice, and
    the deployed policy turns there at once (:func:`eahrl.agents.eahrl.decisions.must_return`);
    the final survivor's feasibility needs no leg back, as its delivery ends the mission
    (beyond the paper, whose test asks every target for the way back)."""
    last_resort_reserve: float = 0.1
    """The last-resort rule's reserve, a fraction of the pack kept beyond the margin."""
    tour_finish: bool = False
    """A survivor needs no way back when B_est of the rest of the mission from it (serving
    every survivor left, the best order, :mod:`eahrl.agents.eahrl.tour`) is cheaper than the
    way home and fits the charge with the margin: the last survivor's rule of
    ``last_resort`` for every survivor. In wind the way home upwind can cost several times
    the way out, and asking for it at every choice sends the drone to recharge missions that
    fit one charge (beyond the paper)."""
    use_predictor: bool = True
    """False: the --no-predictor ablation (no B_est, no feasibility mask, no λ term)."""
    use_her: bool = True
    """False: the --no-her ablation (LLC replay without relabeling)."""
    switch_mode: str = "adaptive"
    """never | always | adaptive (paper 4.2.3): adaptive hands the budget to the HLC's ΔB once
    its error in Wh on the flown legs is below the predictor's. --no-predictor forces always."""
    switch_min_episodes: int = 1000
    """Episodes before the adaptive switch may happen (paper: 1000)."""
    mask_infeasible: bool = True
    """Remove infeasible targets from the HLC's choice (they still cost R_H2 if chosen)."""
    margin_floor: float = 0.15
    """Fixed part of the feasibility margin (hrl/feasibility.py)."""
    adaptive_margin: bool = True
    """Grow the margin with the predictor's observed relative error."""
    cruise_speed_mps: float = 10.0
    """Speed of the straight legs B_est is computed for (about the energy-optimal per metre)."""
    energy_source: str = "lstm"
    """Who answers the energy questions: lstm (the shipped Bi-LSTM predictor) or physics (the
    simulator's power model); see :mod:`eahrl.battery.cruise_power`."""
    her_strategies: tuple[str, ...] = ("future", "failure")
    """LLC relabeling: future within the option, plus paper 4.4's failure relabeling."""
    n_sampled_goal: int = 4
    """HER: relabeled samples per real one."""
    hlc_updates_every: int = 8
    """Environment steps between HLC updates: about one update per option, as options span
    several steps (and an update scores nine candidate rows per sample)."""
    hlc_buffer_size: int = 100_000
    """HLC replay capacity in options, per seed."""
    hlc_learning_starts: int = 200
    """Options with uniformly random HLC choices before the HLC acts on its policy."""

    REMOVED_SETTINGS: ClassVar[dict[str, tuple[object, str]]] = {
        "hlc_critic_taken_row": (True, "the HLC critic loss on every candidate's row was "
                                       "removed (the loss uses the taken candidate's row)"),
    }
    """Settings a saved ``config.json`` may still carry: {name: (the value that means what
    the method does now, what changed)}. That value is read as the method; any other is
    refused (:func:`eahrl.agents.settings.from_dict`)."""
    ADDED_SETTINGS: ClassVar[dict[str, object]] = {
        "path_estimate": "straight", "energy_price": "per_step", "governor": False,
        "turn_cap": False, "tour_lookahead": False, "tour_prune": 0.0,
        "stall_guard": False, "pad_approach": False, "last_resort": False,
        "last_resort_reserve": 0.1, "tour_finish": False,
    }
    """Settings added after the first saved configs of format 1 (agents ``eahrl-agent/1``
    and run ``config.json`` files; the shipped ``--pretrained eahrl`` lacks them): what a
    config without one did (straight-line B_est, λ per step, no governor, no turn cap, no
    tour lookahead or pruning, no stall guard, no pad approach, no last-resort rule). Every
    other setting missing is refused (:func:`eahrl.agents.settings.from_dict`). A run
    rebuilt this way loads its policy; its training state does not resume (its switch and
    lane records have another layout; the fingerprint refuses)."""

    def __post_init__(self):
        if self.switch_mode not in ("never", "always", "adaptive"):
            raise ValueError(f"switch_mode: never, always or adaptive, got {self.switch_mode!r}")
        if self.energy_source not in SOURCES:
            raise ValueError(f"energy_source: lstm or physics, got {self.energy_source!r}")
        if self.energy_price not in ("per_metre", "per_step"):
            raise ValueError(f"energy_price: per_metre or per_step, got {self.energy_price!r}")
        if self.path_estimate not in ("detour", "straight"):
            raise ValueError(f"path_estimate: detour or straight, got {self.path_estimate!r}")
        if self.turn_cap and not self.governor:
            raise ValueError("turn_cap: only with governor=true (it is one of its caps)")
        if self.horizon < 1:
            raise ValueError("horizon must be at least 1")
        check_ranges(self, positive=("cruise_speed_mps",),
                     at_least_one=("hlc_updates_every", "hlc_buffer_size"),
                     non_negative=("energy_lambda", "switch_min_episodes", "n_sampled_goal",
                                   "hlc_learning_starts"),
                     fractions=("margin_floor", "tour_prune", "last_resort_reserve"))
        check_rewards(self.rewards)

    @property
    def effective_switch_mode(self) -> str:
        # Without a predictor there is nothing to trust before the switch.
        return self.switch_mode if self.use_predictor else "always"

    @property
    def effective_lambda(self) -> float:
        return self.energy_lambda if self.use_predictor else 0.0
