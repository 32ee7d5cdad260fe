"""Gymnasium environments over the JAX simulator."""

from eahrl.envs.gym_env import SarDeliveryEnv, SarDeliveryVectorEnv

ENV_ID = "eahrl/SarDelivery-v0"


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
