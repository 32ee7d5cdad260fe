"""A trained agent as ONNX graphs that a drone's computer runs with onnxruntime alone.

    folder = export_onnx(load_agent("eahrl", scenario="E1"), Path("eahrl-onnx"))

The folder holds:

- ``init.onnx``: the onboard observation (:mod:`eahrl.sim.onboard`) of a mission's start ->
  the policy state, leaf by leaf (``act.onnx`` takes them as ``state_0``, ``state_1``, ...).
- ``act.onnx``: the onboard observation and the policy state -> the action (shape (2,), in
  [-1, 1]) and the next policy state, in that order.
- ``agent.json``: the names, shapes and dtypes of those inputs and outputs, the onboard
  layout, the scenario the graphs were made for, and the agent's own ``config.json``.
- ``run_agent.py``: a runner of both graphs that needs only NumPy and onnxruntime
  (:mod:`eahrl.agents.onnx_runner`, copied), to fly or to replay recorded observations.

Each graph is the whole decision, not only the networks: both levels' actors, the high level's
view with B_est (the battery predictor's cruise-power table, which is all of the predictor the
policy reads at run time, is a constant of the graph), the option rules and the flight
guards. So the runner holds no logic of its own to drift from the Python agent's. The
scenario's parameters (pack, airframe, area, obstacle radius) are constants too: a graph is
made for one scenario, and ``agent.json`` names it.

The graphs are converted by jax2onnx from the same functions the Python agent runs. Before
conversion each function is traced to a jaxpr and replayed with two rewrites that change no
value: nested calls are inlined, and a select between booleans runs on uint8, as
onnxruntime has no boolean ``Where``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from eahrl import io
from eahrl.agents.deployed import Agent, keyless_pair
from eahrl.sim.onboard import ONBOARD_LAYOUT, ONBOARD_SIZE, state_from_onboard

FORMAT = "eahrl-onnx/1"
RUNNER = Path(__file__).with_name("onnx_runner.py")
OPSET = 18


def _replay(jaxpr, consts, *args):
    """Evaluate ``jaxpr`` primitive by primitive, inlining nested calls and running boolean
    selects on uint8 (the module docstring says why)."""
    env = {}

    def read(var):
        return var.val if isinstance(var, jcore.Literal) else env[var]

    env.update(zip(jaxpr.constvars, consts, strict=True))
    env.update(zip(jaxpr.invars, args, strict=True))
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        inner = eqn.params.get("jaxpr") if eqn.primitive.name in ("pjit", "jit") else \
            eqn.params.get("call_jaxpr") if eqn.primitive.name.startswith("custom_") else None
        if inner is not None:
            outs = _replay(inner.jaxpr, inner.consts, *ins)
        elif eqn.primitive.name == "select_n" and eqn.outvars[0].aval.dtype == jnp.bool_:
            cases = [c.astype(jnp.uint8) for c in ins[1:]]
            outs = [lax.select_n(ins[0], *cases).astype(jnp.bool_)]
        else:
            outs = eqn.primitive.bind(*ins, **eqn.primitive.get_bind_params(eqn.params))
            if not eqn.primitive.multiple_results:
                outs = [outs]
        env.update(zip(eqn.outvars, outs, strict=True))
    return [read(v) for v in jaxpr.outvars]


def _to_onnx(fn, examples, input_names, name: str) -> bytes:
    """The ONNX model of ``fn`` at the shapes of ``examples``. Its outputs keep the
    converter's names (two outputs may be one value, which one name cannot tell apart);
    they are read in order."""
    try:
        from jax2onnx import to_onnx
    except ImportError:
        raise ValueError('the ONNX export needs jax2onnx: pip install "eahrl[onnx]"') from None

    closed = jax.make_jaxpr(fn)(*examples)
    # The serialiser notes each scalar it leaves untyped (the graph runs the same); not news.
    logging.getLogger("onnx_ir").setLevel(logging.ERROR)
    model = to_onnx(lambda *a: tuple(_replay(closed.jaxpr, closed.consts, *a)),
                    [jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype) for x in examples],
                    model_name=name, opset=OPSET, input_names=input_names)
    return model.SerializeToString()


def _leaf_specs(leaves, prefix: str) -> list[dict]:
    return [{"name": f"{prefix}{i}", "shape": list(np.shape(x)),
             "dtype": str(np.asarray(x).dtype)} for i, x in enumerate(leaves)]


def export_onnx(agent: Agent, out: Path, scenario_name: str = "") -> Path:
    """Write ``agent`` as ONNX graphs into the folder ``out`` (written whole, then renamed in:
    an export cut short leaves no half folder); returns ``out``."""
    out = Path(out)
    params, weights = agent.params, agent.policy.weights
    init, act = keyless_pair(agent.policy)
    example = np.asarray(jax.jit(_example_onboard)(params))
    first_state = init(weights, state_from_onboard(example), params)
    leaves, treedef = jax.tree_util.tree_flatten(first_state)
    state_in = _leaf_specs(leaves, "state_")

    def init_graph(onboard):
        return tuple(jax.tree_util.tree_leaves(
            init(weights, state_from_onboard(onboard), params)))

    def act_graph(onboard, *state_leaves):
        ps = jax.tree_util.tree_unflatten(treedef, state_leaves)
        action, ps = act(weights, ps, state_from_onboard(onboard), params)
        return (action, *jax.tree_util.tree_leaves(ps))

    meta = {"format": FORMAT, "name": agent.name, "scenario": scenario_name,
            "onboard_size": ONBOARD_SIZE,
            "onboard_layout": [[n, list(s), m] for n, s, m in ONBOARD_LAYOUT],
            "state": state_in,
            "action": {"shape": [2], "dtype": "float32"}, "opset": OPSET,
            "agent_config": agent.config}
    files = {
        "init.onnx": _to_onnx(init_graph, [example], ["onboard"], "init"),
        "act.onnx": _to_onnx(act_graph, [example, *leaves],
                             ["onboard", *(s["name"] for s in state_in)], "act"),
        "run_agent.py": RUNNER.read_bytes(),
        "agent.json": io.json_text(meta).encode(),
    }
    return io.write_folder(out, files)


def _example_onboard(params):
    """An onboard vector of a real mission (seed 0), to trace the graphs with."""
    from eahrl.sim.core import reset
    from eahrl.sim.onboard import onboard_vector

    return onboard_vector(reset(jax.random.PRNGKey(0), params)[1])


def read_agent_json(folder: Path) -> dict:
    """An ONNX export's ``agent.json``, or a one-line ValueError naming what is wrong."""
    path = Path(folder) / "agent.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable ({type(exc).__name__})") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: not an eahrl ONNX export (format {meta.get('format')!r})")
    return meta
