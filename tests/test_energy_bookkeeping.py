"""The physics pinned against independent computations:

(a) energy bookkeeping step by step: each step's battery drop and ``energy_wh`` increase equal
    the power model's power times the time flown in that step, the partial steps at a crash,
    a depletion and the last delivery included, and ``energy_wh`` is the sum of the steps;
(b) the hover and cruise power of the simulated airframe, computed by hand;
(c) the vector env: ``final_obs`` is the single env's terminal observation, and seeded resets.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import VECTOR_LANES

from eahrl import sim
from eahrl.energy.defaults import default_power_params
from eahrl.energy.power_model import electrical_power, max_feasible_speed, within_motor_limits
from eahrl.envs import SarDeliveryEnv, SarDeliveryVectorEnv
from eahrl.policies import get_policy
from eahrl.rollout import init_policy_states
from eahrl.sim.core import commanded_motion
from eahrl.sim.geometry import segment_circle_entry, wrap_angle
from eahrl.sim.scenarios import PRESETS, with_overrides

# ---------------------------------------------------------------------------------------------
# (a) Energy bookkeeping, step by step.
# ---------------------------------------------------------------------------------------------

N_MISSIONS = 12


_reset_batch = jax.jit(jax.vmap(sim.reset, in_axes=(0, None)))


def traced_rollout(policy, params, seed, n_steps):
    """Every step's state before and after, the action, and the step's outputs."""
    keys = jax.random.split(jax.random.PRNGKey(seed), N_MISSIONS)
    _, states = _reset_batch(keys, params)
    policy_states = init_policy_states(policy, states, params, keys)
    final, trace = _traced_run(policy, n_steps)(policy_states, states, keys, params)
    return jax.device_get(final), jax.device_get(trace)


@functools.lru_cache
def _traced_run(policy, n_steps):
    """The traced scan of ``policy``: the scenario and the keys are arguments, so the cases of
    one policy and length share one program."""
    def one(policy_state, state, key, t, params):
        action, policy_state = policy.act(jax.random.fold_in(key, t), policy_state, state, params)
        _, new, reward, terminated, truncated, info = sim.step(key, state, action, params)
        return policy_state, new, dict(before=state, after=new, action=action, info=info,
                                       terminated=terminated, truncated=truncated)

    @jax.jit
    def run(policy_states, states, keys, params):
        def body(carry, t):
            policy_states, states = carry
            policy_states, states, record = jax.vmap(one, in_axes=(0, 0, 0, None, None))(
                policy_states, states, keys, t, params)
            return (policy_states, states), record

        (_, final), trace = jax.lax.scan(body, (policy_states, states), jnp.arange(n_steps))
        return final, trace

    return run


def flat(tree):
    """[steps, missions, ...] -> [steps * missions, ...] NumPy arrays."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((-1,) + np.shape(x)[2:]), tree)


def expected_step_energy(trace, params):
    """The energy (Wh) of every live step, from the power model and the time flown.

    The flight condition of a step is read off the states: mass from the targets still
    unserved before it, speeds v0 (before) and v1 (after; on a failed step, where the speed
    is zeroed, the commanded one, checked against the heading actually flown), heading change.
    The time flown is the whole ``dt_s`` on an ordinary step, the flown length / mean speed on
    the step that ends at a crash or at the last delivery, and battery / power on a depletion.
    """
    b, a, info = flat(trace["before"]), flat(trace["after"]), flat(trace["info"])
    action = flat(trace["action"])
    terminated = flat(trace["terminated"])
    live = ~b.done
    dt = float(params.dt_s)
    power = params.power
    mass = power.airframe_mass_kg + np.sum(np.where(b.served, 0.0, b.payloads_kg), axis=-1)
    failed = info["collision"] | info["depleted"]
    landed = info["recharged"]  # a recharge lands: the speed after it is 0, not the flown one
    dpsi = np.asarray(jax.jit(wrap_angle)(a.heading - b.heading))

    # The commanded motion, used for v1 only where the flown speed is not recorded (failures).
    # each model call jitted whole: eager, it would compile a program per operation
    cmd_v1, cmd_dpsi, _, _ = jax.jit(jax.vmap(commanded_motion, in_axes=(0, 0, None)))(
        jax.tree_util.tree_map(jnp.asarray, b), jnp.asarray(action), params)
    cmd_v1, cmd_dpsi = np.asarray(cmd_v1), np.asarray(cmd_dpsi)
    np.testing.assert_allclose(cmd_dpsi[live], dpsi[live], atol=2e-6)
    ok = live & ~failed & ~landed
    np.testing.assert_allclose(cmd_v1[ok], a.speed[ok], atol=1e-6)
    np.testing.assert_array_equal(a.speed[landed], 0.0)
    v0 = b.speed
    v1 = np.where(failed | landed, cmd_v1, a.speed)

    # Where the command is within the motors' limits, it is flown exactly (no hidden cap).
    clipped = np.clip(action, -1.0, 1.0)
    v_cmd = np.clip(v0 + clipped[:, 0] * params.max_accel_mps2 * dt, 0.0, params.max_speed_mps)
    turn_cmd = clipped[:, 1] * params.max_yaw_rate_rps
    v_cap = jax.jit(jax.vmap(
        lambda m: max_feasible_speed(power, m, jnp.float32(params.max_speed_mps))))(
        jnp.asarray(mass, jnp.float32))
    within = jax.jit(within_motor_limits)(power, 0.5 * (v0 + v_cmd), mass, (v_cmd - v0) / dt,
                                          turn_cmd)
    feasible = np.asarray(within) & (v_cmd <= np.asarray(v_cap))
    exact = live & feasible
    np.testing.assert_allclose(v1[exact], v_cmd[exact], atol=1e-5)
    np.testing.assert_allclose(dpsi[exact], turn_cmd[exact] * dt, atol=2e-6)

    v_mean = 0.5 * (v0 + v1)
    power_w = np.asarray(jax.jit(electrical_power)(power, v_mean, mass, (v1 - v0) / dt,
                                                   dpsi / dt))
    flown_m = np.linalg.norm(a.position - b.position, axis=-1)
    moving = v_mean > 1e-3
    tau = np.where(terminated & moving, flown_m / np.where(moving, v_mean, 1.0), dt)
    depleted = info["depleted"]
    tau = np.where(depleted, b.battery_wh * 3600.0 / power_w, tau)
    # A landing step flies until the segment enters the station's zone.
    heading = np.stack([np.cos(a.heading), np.sin(a.heading)], -1)
    p1 = b.position + (v_mean * dt)[:, None] * heading
    s_station = np.asarray(jax.jit(jax.vmap(segment_circle_entry, in_axes=(0, 0, 0, None)))(
        jnp.asarray(b.position), jnp.asarray(p1), jnp.asarray(b.station),
        params.reach_radius_m))
    # Entering the zone ends the step there; a drone already in it lands by stopping, a
    # whole step flown where it is.
    entered = landed & ~np.asarray(b.at_station)
    tau = np.where(entered, s_station * dt, tau)
    energy_wh = np.where(live, power_w * tau / 3600.0, 0.0)

    # The time flown is consistent with the segment: a whole step unless the mission ended.
    assert np.all(tau[live] <= dt + 1e-4)
    full = live & ~terminated & ~entered
    np.testing.assert_allclose(a.position[entered], b.station[entered])
    np.testing.assert_allclose(flown_m[full], v_mean[full] * dt, atol=1e-3)
    np.testing.assert_allclose(flown_m[depleted], (v_mean * tau)[depleted], atol=1e-3)
    # A depletion happens only when the whole step would need more than is left.
    assert np.all(power_w[depleted] * dt / 3600.0 > b.battery_wh[depleted])
    return dict(energy_wh=energy_wh, power_w=power_w, tau=tau, live=live,
                terminated=terminated, depleted=depleted, before=b, after=a, info=info,
                shape=np.shape(trace["terminated"]))


def check_bookkeeping(final, trace, params):
    e = expected_step_energy(trace, params)
    b, a, info, live = e["before"], e["after"], e["info"], e["live"]
    want = e["energy_wh"]
    tol = dict(rtol=1e-4, atol=2e-5)  # 2e-5 Wh: 0.05 % of a hover step

    np.testing.assert_allclose(info["power_w"][live], e["power_w"][live], rtol=1e-5)
    np.testing.assert_allclose(info["step_energy_wh"], want, **tol)
    np.testing.assert_allclose(a.energy_wh - b.energy_wh, want, **tol)
    recharged = info["recharged"]
    drop = np.where(live & ~recharged, b.battery_wh - a.battery_wh, 0.0)
    np.testing.assert_allclose(drop, np.where(recharged, 0.0, want), **tol)
    np.testing.assert_allclose(a.battery_wh[recharged], params.battery_wh)
    np.testing.assert_array_equal(a.battery_wh[e["depleted"]], 0.0)
    # Finished missions spend nothing.
    np.testing.assert_array_equal(a.energy_wh[~live], b.energy_wh[~live])
    np.testing.assert_array_equal(a.battery_wh[~live], b.battery_wh[~live])

    # energy_wh is the sum of the steps.
    per_mission = want.reshape(e["shape"]).sum(0)
    np.testing.assert_allclose(np.asarray(final.energy_wh), per_mission, rtol=1e-5, atol=1e-5)
    reported = info["step_energy_wh"].reshape(e["shape"]).sum(0)
    np.testing.assert_allclose(np.asarray(final.energy_wh), reported, rtol=1e-5, atol=1e-5)
    assert np.all(np.asarray(final.done))  # every mission ended inside the traced steps
    return e


def count(e, kind):
    """How many steps of this kind happened; crash, depletion and success steps count only
    when flown for part of ``dt_s`` (the partial steps the check is there to cover)."""
    info = e["info"]
    if kind == "recharged":
        return int(np.sum(info["recharged"]))
    event = {"collision": info["collision"], "depleted": info["depleted"],
             "success": info["is_success"]}[kind]
    return int(np.sum(event & (e["tau"] < 0.999)))


@pytest.mark.parametrize("case, policy, overrides, covers", [
    # Planner on E1: every mission ends at its last delivery, part-way through a step.
    ("E1", "planner", {}, {"success": N_MISSIONS}),
    # A battery far too small for the tour: every mission ends in a depletion mid-step.
    ("E1", "planner", {"battery_wh": 0.5}, {"depleted": N_MISSIONS}),
    # Random actions on the training scenario: crashes (obstacles, the edge) mid-step.
    ("train", "random", {}, {"collision": N_MISSIONS // 2}),
    # A 3 Wh battery on the training scenario: the planner's tours recharge at the station.
    ("train", "planner", {"battery_wh": 3.0}, {"recharged": 3, "success": 3}),
])
def test_energy_is_power_times_time_flown_every_step(case, policy, overrides, covers):
    scenario = with_overrides(PRESETS[case], **overrides) if overrides else PRESETS[case]
    params = scenario.to_params()
    # every case the same length (all end well before it): one program per policy, and the
    # checks' own operations compile for one shape
    n_steps = params.max_steps
    final, trace = traced_rollout(get_policy(policy), params, seed=3, n_steps=n_steps)
    e = check_bookkeeping(final, trace, params)
    for kind, at_least in covers.items():  # the steps this case is there to cover happened
        assert count(e, kind) >= at_least, kind


# ---------------------------------------------------------------------------------------------
# (b) Hover and cruise power of the simulated airframe, by hand.
# ---------------------------------------------------------------------------------------------

# The shipped coefficients (src/eahrl/data/power_params.json: fitted on the M100, scaled to the
# paper's airframe), written out so that a change of the file shows up here.
M = 1.2726  # kg, airframe (paper Table 3), no payload
G = 9.81  # m/s^2
RHO = 1.225  # kg/m^3
R = 0.127  # m, rotor radius; 4 rotors
KAPPA = 1.0995806575722107
C_PROFILE = 0.5183927517985718  # W / N^1.5
U_TIP = 80.0  # m/s
F = 0.061934247964832385  # m^2, flat-plate area
ETA = 0.7
P_AVIONICS = 0.0  # W


def test_the_simulator_uses_the_coefficients_written_out_here():
    p = default_power_params()
    got = (p.airframe_mass_kg, p.air_density, p.rotor_radius_m, p.n_rotors, p.kappa_induced,
           p.c_profile, p.tip_speed_mps, p.flat_plate_area_m2, p.efficiency, p.avionics_w)
    assert got == (M, RHO, R, 4, KAPPA, C_PROFILE, U_TIP, F, ETA, P_AVIONICS)
    assert PRESETS["E1"].to_params().power == p


def test_hover_power_by_hand():
    # Hover: v = a = r = 0, so no drag and the rotors carry the weight:
    #   T    = m g                      = 1.2726 * 9.81              = 12.4842 N
    #   A    = 4 pi R^2                 = 4 pi 0.127^2               = 0.202683 m^2
    #   v_h  = sqrt(T / (2 rho A))      = sqrt(12.4842 / 0.496573)   = 5.01405 m/s
    #   v_i  = v_h at v = 0
    #   P_i  = kappa T v_i              = 1.09958 * 12.4842 * 5.01405 = 68.830 W
    #   P_p  = c T^1.5 (1 + 0)          = 0.518393 * 12.4842^1.5      = 22.867 W
    #   P    = P_av + (P_i + P_p) / eta = (68.830 + 22.867) / 0.7     = 130.99 W
    thrust = M * G
    disk = 4 * math.pi * R**2
    v_h = math.sqrt(thrust / (2 * RHO * disk))
    hand = P_AVIONICS + (KAPPA * thrust * v_h + C_PROFILE * thrust**1.5) / ETA
    assert hand == pytest.approx(130.995, abs=1e-3)
    model = float(electrical_power(default_power_params(), 0.0, M))
    assert model == pytest.approx(hand, rel=2e-6)


def test_cruise_power_at_10_mps_by_hand():
    # Level flight at v = 10 m/s, no acceleration, no turn:
    #   D    = rho F v^2 / 2            = 0.6125 * 0.0619342 * 100       = 3.79347 N
    #   T    = sqrt((m g)^2 + D^2)      = sqrt(12.4842^2 + 3.79347^2)    = 13.0478 N
    #   v_h^2 = T / (2 rho A)           = 13.0478 / 0.496573             = 26.2757 m^2/s^2
    #   v_i  = sqrt(sqrt(v^4/4 + v_h^4) - v^2/2) = sqrt(sqrt(2500 + 690.41) - 50) = 2.54632 m/s
    #   P_i  = kappa T v_i              = 1.09958 * 13.0478 * 2.54632    = 36.532 W
    #   P_p  = c T^1.5 (1 + 3 v^2/U^2)  = 0.518393 * 47.131 * 1.046875   = 25.578 W
    #   P_d  = D v                      = 37.935 W
    #   P    = (36.532 + 25.578 + 37.935) / 0.7                          = 142.92 W
    v = 10.0
    drag = 0.5 * RHO * F * v**2
    thrust = math.sqrt((M * G) ** 2 + drag**2)
    v_h2 = thrust / (2 * RHO * 4 * math.pi * R**2)
    v_i = math.sqrt(math.sqrt(v**4 / 4 + v_h2**2) - v**2 / 2)
    mech = (KAPPA * thrust * v_i + C_PROFILE * thrust**1.5 * (1 + 3 * v**2 / U_TIP**2)
            + drag * v)
    hand = P_AVIONICS + mech / ETA
    assert hand == pytest.approx(142.921, abs=1e-3)
    model = float(electrical_power(default_power_params(), v, M))
    assert model == pytest.approx(hand, rel=2e-6)
    # And what the simulator charges for one such step: cruise at 10 m/s for dt = 1 s.
    params = PRESETS["E1"].to_params()
    _, state = jax.jit(sim.reset)(jax.random.PRNGKey(0), params)
    state = state.replace(speed=jnp.float32(10.0), payloads_kg=jnp.zeros_like(state.payloads_kg))
    _, new, _, terminated, _, info = jax.jit(sim.step)(jax.random.PRNGKey(0), state, jnp.zeros(2),
                                                       params)
    assert not bool(terminated)
    assert float(info["power_w"]) == pytest.approx(hand, rel=2e-6)
    assert float(info["step_energy_wh"]) == pytest.approx(hand / 3600.0, rel=2e-6)


# ---------------------------------------------------------------------------------------------
# (c) The vector env: final observations and seeded resets.
# ---------------------------------------------------------------------------------------------


N_LANES = VECTOR_LANES  # one vmapped program for both vector-env tests and other files


def test_vector_final_obs_is_the_single_envs_terminal_observation():
    n = N_LANES
    venv = SarDeliveryVectorEnv(n, "train")
    single = SarDeliveryEnv("train")
    single.reset(seed=0)
    venv.reset(seed=11)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(200):
        lanes_before = venv.states
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rewards, term, trunc, infos = venv.step(actions)
        done = term | trunc
        np.testing.assert_array_equal(infos["_final_obs"], done)
        for i in np.flatnonzero(done):
            # The single env flying lane i's mission from the same state with the same action.
            single.reset(seed=0)
            single._state = jax.tree_util.tree_map(lambda x, i=i: x[i], lanes_before)
            s_obs, s_reward, s_term, s_trunc, s_info = single.step(actions[i])
            assert (s_term, s_trunc) == (bool(term[i]), bool(trunc[i]))
            assert s_reward == pytest.approx(float(rewards[i]), abs=1e-6)
            for key in s_obs:
                np.testing.assert_array_equal(infos["final_obs"][key][i], s_obs[key])
            # ... while the returned observation is already the next mission's first one.
            assert not np.array_equal(obs["observation"][i], s_obs["observation"])
            assert int(venv.states.step[i]) == 0
            checked += 1
    assert checked >= 5


def test_vector_env_seeded_resets():
    venv = SarDeliveryVectorEnv(N_LANES, "E1")
    obs_a, _ = venv.reset(seed=5)
    targets_a = np.asarray(venv.states.targets)
    obs_b, _ = venv.reset(seed=5)
    np.testing.assert_array_equal(np.asarray(venv.states.targets), targets_a)
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    # The same seed also gives the same flight afterwards.
    actions = np.tile(np.array([[0.5, 0.2]], np.float32), (N_LANES, 1))
    venv.reset(seed=5)
    first = [venv.step(actions)[0]["observation"] for _ in range(5)]
    venv.reset(seed=5)
    again = [venv.step(actions)[0]["observation"] for _ in range(5)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    # Another seed: other missions, and the lanes of one reset differ from each other.
    venv.reset(seed=6)
    targets_c = np.asarray(venv.states.targets)
    assert not np.array_equal(targets_c, targets_a)
    assert len({targets_a[i].tobytes() for i in range(N_LANES)}) == N_LANES
