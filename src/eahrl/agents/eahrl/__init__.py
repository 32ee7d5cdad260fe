"""``eahrl``: the proposed energy-aware hierarchy (paper 4.2-4.4). Start at
:mod:`eahrl.agents.eahrl.trainer`, which reads top to bottom and names the other parts."""
