"""The prior's neighbour search sharded over devices (ddid_jax.prior.sharded) against the
one-device exact search: on this process's device(s), and in a child process with two simulated
CPU devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``, which must be set before JAX
starts)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np

CHECK = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    from ddid_jax.prior.knn import nearest
    from ddid_jax.prior.sharded import nearest_sharded, row_mesh, shard_database

    rng = np.random.default_rng(0)
    n, dim, nq, k = 1001, 7, 23, 12  # n odd: the last shard is padded
    ex = rng.normal(size=(n, dim))
    ex[500] = ex[3]  # a tie across the two shards
    prim = rng.integers(0, 3, size=n)
    prim[rng.permutation(n)[:1]] = 3  # primitive 3: one example, fewer than k
    q = rng.normal(size=(nq, dim))
    q[0] = ex[3]
    qp = rng.integers(0, 4, size=nq)
    qp[0] = prim[3] = prim[500]
    w = rng.uniform(0.5, 2.0, size=dim)
    ref = nearest(jnp.asarray(q), jnp.asarray(qp), jnp.asarray(ex), jnp.asarray(prim), jnp.asarray(w), k=k)
    mesh = row_mesh()
    xs, ps = shard_database(ex, prim, mesh)
    got = nearest_sharded(q, qp, xs, ps, w, k=k, mesh=mesh)
    valid = np.asarray(ref.valid)
    assert np.array_equal(valid, np.asarray(got.valid))
    assert np.array_equal(np.asarray(ref.index)[valid], np.asarray(got.index)[valid])
    np.testing.assert_allclose(np.asarray(got.distance)[valid], np.asarray(ref.distance)[valid], rtol=1e-12, atol=1e-12)
    assert list(np.asarray(got.index)[0, :2]) == [3, 500]  # the tie keeps the lower row first
    assert len(xs.sharding.device_set) == len(jax.devices())
    print("devices", len(jax.devices()), "ok")
    """
)


def _run(devices: int) -> str:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_sharded_search_equals_the_exact_search_on_two_devices():
    assert "devices 2 ok" in _run(2)


def test_sharded_search_on_one_device_in_process():
    import jax
    import jax.numpy as jnp

    from ddid_jax.prior.knn import nearest
    from ddid_jax.prior.sharded import nearest_sharded

    rng = np.random.default_rng(1)
    ex, prim = rng.normal(size=(300, 5)), rng.integers(0, 2, size=300)
    q, qp, w = rng.normal(size=(9, 5)), rng.integers(0, 2, size=9), np.ones(5)
    ref = nearest(jnp.asarray(q), jnp.asarray(qp), jnp.asarray(ex), jnp.asarray(prim), jnp.asarray(w), k=10)
    got = nearest_sharded(q, qp, ex, prim, w, k=10, mesh=jax.sharding.Mesh(np.asarray(jax.devices()[:1]), ("rows",)))
    np.testing.assert_array_equal(np.asarray(got.index), np.asarray(ref.index))
