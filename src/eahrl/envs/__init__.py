"""Gymnasium environments over the JAX simulator."""

ENV_ID = "eahrl/SarDelivery-v0"


def __getattr__(name: str):
    # Lazy: importing ``eahrl`` registers the environment by its string entry point, and must
    # not import the simulator, whose module-level arrays start JAX's backend - after which the
    # CLI can no longer give JAX one CPU device per core (``jax_num_cpu_devices``).
    if name in ("SarDeliveryEnv", "SarDeliveryVectorEnv"):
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


__all__ = ["ENV_ID", "SarDeliveryEnv", "SarDeliveryVectorEnv", "register_envs"]
