"""Agents: one SAC core (:mod:`eahrl.rl.sac`), one replay buffer with hindsight relabeling
(:mod:`eahrl.rl.buffer`), and the algorithms as thin layers over them (:mod:`eahrl.rl.algos`)."""
