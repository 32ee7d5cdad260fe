"""Gymnasium environments over the JAX simulator.

- ``eahrl/SarDelivery-v0``: one mission per episode, the mission reward.
- ``eahrl/SarDeliveryGoal-v0``: the goal task, one leg of a mission per episode; its reward is
  ``compute_reward(achieved_goal, desired_goal, info)`` (a goal environment for HER).
"""

ENV_ID = "eahrl/SarDelivery-v0"
GOAL_ENV_ID = "eahrl/SarDeliveryGoal-v0"

_LAZY = ("SarDeliveryEnv", "SarDeliveryVectorEnv", "SarDeliveryGoalEnv",
         "SarDeliveryGoalVectorEnv")


def __getattr__(name: str):
    # Lazy: importing ``eahrl`` registers the environments by their string entry points, and
    # must not import the simulator, whose module-level arrays start JAX's backend - after
    # which the CLI can no longer give JAX one CPU device per core (``jax_num_cpu_devices``).
    if name in _LAZY:
        from eahrl.envs import gym_env

        return getattr(gym_env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register_envs() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="eahrl.envs.gym_env:SarDeliveryEnv",
            vector_entry_point="eahrl.envs.gym_env:SarDeliveryVectorEnv",
            max_episode_steps=None,  # the core truncates at the scenario's max_steps itself
        )
    if GOAL_ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=GOAL_ENV_ID,
            entry_point="eahrl.envs.gym_env:SarDeliveryGoalEnv",
            vector_entry_point="eahrl.envs.gym_env:SarDeliveryGoalVectorEnv",
            max_episode_steps=None,  # truncated at the scenario's max_steps by the core
            # gym.make returns the env itself: Gymnasium's wrappers do not forward
            # compute_reward, which HER and SB3's check_env call on what they are given. The
            # env does the wrappers' checks itself (reset before step, action shape and
            # values), see SarDeliveryGoalEnv.
            order_enforce=False, disable_env_checker=True,
        )


__all__ = ["ENV_ID", "GOAL_ENV_ID", *_LAZY, "register_envs"]
