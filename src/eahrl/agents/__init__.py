"""The algorithms, each one module over the one SAC core and the one driver (:mod:`eahrl.rl`).

- :mod:`~eahrl.agents.sac`: flat SAC; :mod:`~eahrl.agents.sac_her`: SAC + HER;
  :mod:`~eahrl.agents.hac`: HAC + SAC; :mod:`eahrl.agents.eahrl`: the proposed method.
- :mod:`~eahrl.agents.goal_conditioned` and :mod:`~eahrl.agents.rewards`: the low level and
  the reward constants both hierarchies share.
- :mod:`~eahrl.agents.registry`: where they are named; :mod:`~eahrl.agents.algorithm` and
  :mod:`~eahrl.agents.settings`: what a registry record holds and how configs are set.
- :mod:`~eahrl.agents.loading`: any trained run or shipped agent as a Policy.
"""
