"""Sharded and unsharded runs give the same results: 4 forced CPU devices, in a subprocess (the
device count is fixed when JAX starts)."""

import os
import pathlib
import re
import subprocess
import sys
import textwrap

import jax
import pytest

from mjxcoach import sharding
from mjxcoach.config import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from mjxcoach.config import get_config
    from mjxcoach.skills.library import synthetic_library
    from mjxcoach.teach.stage import simulate_replications
    config = get_config("quick", {"teach.protocol.practice": 1, "teach.protocol.trial": 4,
                                  "teach.protocol.training": 8, "teach.protocol.evaluation": 4})
    lib = synthetic_library(config.sim, n=6)
    one, _ = simulate_replications(config, lib, 2, 8, chunk=8, progress=False, devices=1)
    four, _ = simulate_replications(config, lib, 2, 8, chunk=8, progress=False, devices=4)
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(four)):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind == "f":  # XLA may fuse the sharded program differently: float rounding
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        else:  # every serve, skill, instruction and outcome is identical
            np.testing.assert_array_equal(a, b)
    print("SHARDED_EQUALS_UNSHARDED", int(np.asarray(one.outcome).sum()))
""")


PPO_SCRIPT = textwrap.dedent("""
    import chex, jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from test_rl_ppo import PointMass, _config
    from mjxcoach.rl import ppo
    config = _config(**{"rl.ppo.total_env_steps": 32 * 20 * 4, "rl.ppo.updates_per_chunk": 2})
    trainer = ppo.make_trainer(config.rl, PointMass())
    key = jax.random.PRNGKey(0)
    one, rec_one = ppo.fit(trainer, key, progress=False, devices=1)
    four, rec_four = ppo.fit(trainer, key, progress=False, devices=4)
    assert len(four.env_state.obs.sharding.device_set) == 4  # the env axis really is split
    chex.assert_trees_all_close(one.params, four.params, rtol=1e-4, atol=1e-5)
    for r1, r4 in zip(rec_one, rec_four):
        np.testing.assert_allclose(r1["episode_return"], r4["episode_return"], rtol=1e-4)
    print("SHARDED_EQUALS_UNSHARDED")
""")


def _run_on_4_devices(script):
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "")
               + " --xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED_EQUALS_UNSHARDED" in out.stdout


def test_study_sharded_over_4_devices_equals_one_device():
    _run_on_4_devices(SCRIPT)


def test_ppo_sharded_over_4_devices_equals_one_device():
    """The env axis split over 4 devices, gradients all-reduced: the same parameters."""
    _run_on_4_devices(PPO_SCRIPT)


def test_mesh_and_divisibility_errors_name_the_field():
    mesh = sharding.make_mesh()
    assert mesh.devices.size == len(jax.devices())
    with pytest.raises(ConfigError, match="devices=99"):
        sharding.make_mesh(99)
    sharding.check_divisible(8 * mesh.devices.size, mesh, "rl.ppo.num_envs")
    if mesh.devices.size > 1:
        with pytest.raises(ConfigError, match="rl.ppo.num_envs"):
            sharding.check_divisible(mesh.devices.size + 1, mesh, "rl.ppo.num_envs")


def test_a_batch_beyond_the_machines_memory_is_refused_before_allocating():
    import jax
    import jax.numpy as jnp

    one = {"qpos": jax.ShapeDtypeStruct((1000,), jnp.float32)}  # 4 KB per element
    sharding.check_batch_fits(one, 16, "sim.num_envs")  # 64 KB: fits
    have = sharding.device_memory_bytes()
    assert have is not None and have > 2**20
    too_many = 2 * have // 4000 + 1  # twice the memory, in elements
    with pytest.raises(ConfigError, match=rf"sim.num_envs={too_many} is invalid: its states "
                       r"alone need .* GiB \(3.9 KiB each\), more than"):
        sharding.check_batch_fits(one, too_many, "sim.num_envs")
    # a leaf the whole batch holds once (MuJoCo Warp's contact buffer) is not counted per element
    one["contacts"] = jax.ShapeDtypeStruct((have // 8,), jnp.float32)  # half the memory
    per = (have // 8 * 4 + 4000) / 1024
    with pytest.raises(ConfigError, match=re.escape(f"({per:.1f} KiB each)")):
        sharding.check_batch_fits(one, 2, "sim.num_envs")  # 2 x (half + 4 KB)
    shared = {"qpos": False, "contacts": True}
    sharding.check_batch_fits(one, 16, "sim.num_envs", shared=shared)  # half + 64 KB: fits
    with pytest.raises(ConfigError, match=r"\(3.9 KiB each\)"):
        sharding.check_batch_fits(one, have // 8000 + 1, "sim.num_envs", shared=shared)
