"""The learning machinery every algorithm shares: one SAC core (:mod:`~eahrl.rl.sac`), one
replay buffer with hindsight relabeling (:mod:`~eahrl.rl.buffer`), the single-level loop and
the chunk skeleton (:mod:`~eahrl.rl.loop`), the compiled seed programs
(:mod:`~eahrl.rl.programs`), exact checkpoints (:mod:`~eahrl.rl.checkpoint`) and the one host
driver (:mod:`~eahrl.rl.driver`). The algorithms themselves are in :mod:`eahrl.agents`."""
