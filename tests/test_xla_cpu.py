"""The fixed-carry Threefry lowering on CPU draws exactly JAX's random numbers."""

import json
import os
import subprocess
import sys

import jax
import numpy as np

from eahrl.rl import xla_cpu

xla_cpu.use_fixed_carry_threefry()  # what every trainer's construction does

# Every way the project draws: raw bits, splits (also vmapped), fold_in, the float and integer
# samplers, under jit and eagerly. The child prints them with or without our lowering.
DRAWS = """
import json, jax
from eahrl.rl import xla_cpu
xla_cpu.use_fixed_carry_threefry()
k = jax.random.PRNGKey(11)
j = jax.jit
print(json.dumps({
    "status": xla_cpu.STATUS,
    "bits": j(lambda k: jax.random.bits(k, (7, 5)))(k).tolist(),
    "split": j(lambda k: jax.random.split(k, 9))(k).tolist(),
    "vmapped_split": j(jax.vmap(lambda k: jax.random.split(k, 3)))(jax.random.split(k, 4)).tolist(),
    "fold_in": j(lambda k: jax.random.fold_in(k, 123))(k).tolist(),
    "normal": j(lambda k: jax.random.normal(k, (64, 2)))(k).tolist(),
    "uniform_eager": jax.random.uniform(k, (5,)).tolist(),
    "randint": j(lambda k: jax.random.randint(k, (64,), 3, 20_000))(k).tolist(),
    "categorical": j(lambda k: jax.random.categorical(k, jax.numpy.zeros((8, 5))))(k).tolist(),
    "copies": j(lambda k: jax.random.normal(k, (64,))).lower(k).compile().as_text().count(
        " copy("),
}))
"""


def _draws(jax_lowering: bool) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("EAHRL_JAX_THREEFRY", None)
    if jax_lowering:
        env["EAHRL_JAX_THREEFRY"] = "1"
    out = subprocess.run([sys.executable, "-c", DRAWS], capture_output=True, text=True, env=env,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_draws_are_bit_identical_to_jaxs_lowering():
    theirs, ours = _draws(jax_lowering=True), _draws(jax_lowering=False)
    assert theirs.pop("status").startswith("JAX's lowering kept")
    assert ours.pop("status") == "fixed-carry loop"
    # the point of the lowering: JAX's rotates its loop carry and copies it (16 copies in the
    # program of one normal draw on jax 0.10), ours carries only the data words (4)
    assert ours.pop("copies") < theirs.pop("copies")
    assert theirs.keys() == ours.keys()
    for name in theirs:
        np.testing.assert_array_equal(np.asarray(ours[name]), np.asarray(theirs[name]),
                                      err_msg=name)


def test_hash_matches_the_threefry_reference_vector():
    # Salmon et al. (2011) known-answer test for Threefry-2x32, 20 rounds: key = (0x13198a2e,
    # 0x03707344), counter = (0x243f6a88, 0x85a308d3) -> (0xc4923a9c, 0x483df7a0), as JAX's own
    # test suite checks it.
    out = jax.jit(xla_cpu.threefry2x32)(np.uint32(0x13198A2E), np.uint32(0x03707344),
                                        np.uint32(0x243F6A88), np.uint32(0x85A308D3))
    assert [int(v) for v in out] == [0xC4923A9C, 0x483DF7A0]
