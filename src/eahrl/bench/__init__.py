"""Every benchmark program behind ``eahrl bench``; what they measure is reported, never asserted.

- :mod:`~eahrl.bench.env`: the simulator's throughput, the batched core against the Gymnasium
  loop (``eahrl bench env``).
- :mod:`~eahrl.bench.sac`: the SAC loop on the JAX pendulum (``eahrl bench sac``).
- :mod:`~eahrl.bench.train`: any registered algorithm's loop on the real task, one checkpoint,
  one evaluation (``eahrl bench train``).
- :mod:`~eahrl.bench.updates`: the bare updates both training benchmarks hold a loop against.
"""
