"""ddid_jax.aot: traced programs kept on disk and reused by a new process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddid_jax import aot


class Params(eqx.Module):
    scale: jax.Array
    power: int = eqx.field(static=True)
    table: tuple = eqx.field(static=True)


def _f(p: Params, x):
    return {"y": p.scale * x ** p.power + sum(p.table), "n": jnp.sum(x)}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("DDID_JAX_EXPORT", str(tmp_path))
    return tmp_path


def test_results_equal_plain_jit_and_a_new_instance_loads_without_tracing(folder):
    p = Params(jnp.asarray(2.0), 3, (0.0, 1.0, 2.0, 3.0))
    x = jnp.linspace(0.0, 1.0, 5)
    want = eqx.filter_jit(_f)(p, x)
    first = aot.CachedFunction(_f, name="tests.f")
    got = first(p, x)
    np.testing.assert_array_equal(got["y"], want["y"])
    assert (first.traced, first.loaded) == (1, 0)
    assert len(list(folder.glob("f-*.bin"))) == 1
    first(Params(jnp.asarray(5.0), 3, (0.0, 1.0, 2.0, 3.0)), x)  # new array values: same program
    assert first.traced == 1
    second = aot.CachedFunction(_f, name="tests.f")
    again = second(Params(jnp.asarray(5.0), 3, (0.0, 1.0, 2.0, 3.0)), x)
    assert (second.traced, second.loaded) == (0, 1)
    np.testing.assert_allclose(again["y"], 5.0 * x ** 3 + 6.0)


def test_static_values_and_shapes_key_the_program(folder):
    f = aot.CachedFunction(_f, name="tests.g")
    x = jnp.ones(3)
    f(Params(jnp.asarray(1.0), 2, (0.0, 1.0, 2.0)), x)
    f(Params(jnp.asarray(1.0), 2, (1.0, 2.0, 3.0)), x)  # static values by content
    f(Params(jnp.asarray(1.0), 3, (0.0, 1.0, 2.0)), x)  # static int
    f(Params(jnp.asarray(1.0), 2, (0.0, 1.0, 2.0)), jnp.ones(4))  # shape
    out = f(Params(jnp.asarray(1.0), 2, (1.0, 2.0, 3.0)), x)
    assert f.traced == 4 and len(list(folder.glob("g-*.bin"))) == 4
    np.testing.assert_allclose(out["y"], 1.0 + 6.0)


def test_transformations_and_unkeyable_statics_fall_back_to_plain_tracing(folder):
    f = aot.CachedFunction(_f, name="tests.h")
    p = Params(jnp.asarray(2.0), 2, (0.0,) * 1)
    grad = jax.grad(lambda s: f(Params(s, 2, (0.0,) * 1), jnp.asarray([3.0]))["y"].sum())(jnp.asarray(2.0))
    assert float(grad) == pytest.approx(9.0)
    assert f.traced == 0  # under a trace the plain filter_jit ran

    class Holder(eqx.Module):
        fn: object = eqx.field(static=True)

    g = aot.CachedFunction(lambda h, x: h.fn(x), name="tests.lam")
    assert float(g(Holder(lambda x: x + 1.0), jnp.asarray(1.0))) == 2.0
    assert g.traced == 0 and not list(folder.glob("lam-*.bin"))
    assert f(p, jnp.asarray([1.0]))["y"].shape == (1,)


def test_an_unreadable_file_is_written_anew(folder):
    x = jnp.arange(3.0)
    p = Params(jnp.asarray(1.0), 1, (0.0,) * 2)
    aot.CachedFunction(_f, name="tests.k")(p, x)
    (path,) = folder.glob("k-*.bin")
    path.write_bytes(b"not a program")
    again = aot.CachedFunction(_f, name="tests.k")
    np.testing.assert_allclose(again(p, x)["y"], x)
    assert again.traced == 1 and path.stat().st_size > 100


def test_outputs_must_survive_pickling(folder):
    import optimistix as optx

    f = aot.CachedFunction(lambda x: (x, optx.RESULTS.successful), name="tests.enum")
    with pytest.raises(TypeError, match="does not survive pickling"):
        f(jnp.ones(2))


def test_off_means_plain_jit(monkeypatch, tmp_path):
    monkeypatch.setenv("DDID_JAX_EXPORT", "off")
    f = aot.CachedFunction(_f, name="tests.off")
    f(Params(jnp.asarray(1.0), 1, (0.0,) * 1), jnp.ones(2))
    assert f.traced == 0 and aot.export_dir() is None


def test_a_new_process_reuses_the_program(tmp_path):
    script = textwrap.dedent(
        """
        import jax.numpy as jnp
        import ddid_jax
        from ddid_jax import aot
        f = aot.CachedFunction(lambda x: jnp.sin(x) * 2.0, name="tests.proc")
        print(float(f(jnp.asarray(0.5))), f.traced, f.loaded)
        """
    )
    env = dict(os.environ, DDID_JAX_EXPORT=str(tmp_path))
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True).stdout.split()
            for _ in range(2)]
    assert runs[0][1:] == ["1", "0"] and runs[1][1:] == ["0", "1"]
    assert float(runs[0][0]) == float(runs[1][0]) == pytest.approx(2.0 * np.sin(0.5))


def test_static_numpy_arrays_are_keyed_by_content():
    class Wrapper:  # MJX keeps static numpy arrays in such hash wrappers
        def __init__(self, a):
            self.array = a

    a, b = np.arange(6.0).reshape(2, 3), np.arange(6.0).reshape(2, 3)
    assert aot._describe(Wrapper(a)) == aot._describe(Wrapper(b))
    b[1, 2] = -1.0
    assert aot._describe(Wrapper(a)) != aot._describe(Wrapper(b))
    with pytest.raises(aot._Uncacheable):
        aot._describe(object())


def test_a_program_export_cannot_serialize_runs_plainly_with_a_warning(folder):
    def with_callback(x):
        return jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    f = aot.CachedFunction(with_callback, name="tests.cb")
    with pytest.warns(RuntimeWarning, match="not kept on disk"):
        out = f(jnp.arange(3.0))
    np.testing.assert_allclose(out, [0.0, 2.0, 4.0])
    np.testing.assert_allclose(f(jnp.arange(3.0)), [0.0, 2.0, 4.0])  # no second warning, no file
    assert not list(folder.glob("cb-*.bin"))


def test_a_function_that_fails_to_trace_raises_its_own_error(folder):
    f = aot.CachedFunction(lambda x: x @ jnp.ones((5, 2)), name="tests.bad")
    with pytest.raises(TypeError):
        f(jnp.ones((2, 3)))


_COMPILES: list[str] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, _secs, **_kw: _COMPILES.append(name) if name == "/jax/core/compile/backend_compile_duration" else None
)


def test_host_and_computed_arguments_share_one_executable(folder):
    """jit keys executables on whether an argument is committed (a computed array) or not (a
    host array): a loop feeding a result back would compile the program twice."""
    p = Params(jnp.asarray(2.0), 1, (0.25,))
    f = aot.CachedFunction(_f, name="tests.loop")
    x = np.linspace(0.0, 1.0, 7) + 0.123  # a host array: uncommitted
    out = f(p, x)
    before = len(_COMPILES)
    for _ in range(3):
        out = f(p, out["y"])  # a computed, committed array
    assert len(_COMPILES) == before
    np.testing.assert_allclose(out["y"], 16.0 * x + 0.25 * 15.0)
