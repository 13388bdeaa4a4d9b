"""Regression guard for the jax/jaxlib 0.10.2 CPU miscompile (jax-ml/jax#39103).

With 0.10.2, bond distances computed through jax-md went wrong on CPU once a gather/norm pass
covered 16385 or more pairs (2^14 + 1: the size at which XLA:CPU switches the loop emission).
0.10.1 is correct. These tests compute distances for more pairs than that, through the engine's own
gather/norm path and through jax_md.space, and compare with numpy. They pass on 0.10.1; they could
not be run against 0.10.2 here (it is excluded in pyproject.toml and was not installed), so the
version check below is the guard that does not depend on reproducing the miscompile.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax_md import space

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm
from jaxdem_pod.dem import slots as sl

N_PAIRS = 3 * 16385  # well past the 16385-pair threshold


def test_jax_version_is_not_the_miscompiling_one():
    assert jax.__version__ != "0.10.2", "jax 0.10.2 miscompiles on CPU (jax-ml/jax#39103); use 0.10.1"
    import jaxlib
    assert jaxlib.__version__ != "0.10.2", "jaxlib 0.10.2 miscompiles on CPU (jax-ml/jax#39103); use 0.10.1"


@pytest.fixture(scope="module")
def pairs():
    rng = np.random.default_rng(39103)
    n = 20000
    x = rng.uniform(-0.1, 0.1, (n, 3))
    i = rng.integers(0, n, N_PAIRS)
    j = (i + 1 + rng.integers(0, n - 1, N_PAIRS)) % n
    u = 1e-6 * rng.standard_normal((n, 3))
    return x, i.astype(np.int32), j.astype(np.int32), u


def _reference(x, i, j, u):
    y = x + u
    return np.sqrt(np.sum((y[j] - y[i]) ** 2, axis=1))


@pytest.mark.parametrize("n_pairs", [16384, 16385, N_PAIRS])
def test_engine_gather_norm_path(pairs, n_pairs):
    x, i, j, u = pairs
    i, j = i[:n_pairs], j[:n_pairs]
    slots = sl.make_slots(x, np.full(x.shape[0], 1e-3), i, j)

    @jax.jit
    def dist(u):
        sep = sl.stack3(slots.sep0) + u[slots.j] - u[slots.i]
        return jnp.sqrt(jnp.sum(sep * sep, axis=1)), jnp.linalg.norm(sep, axis=1)

    d1, d2 = (np.asarray(d) for d in dist(jnp.asarray(u)))
    ref = np.sqrt(np.sum((x[j] - x[i] + u[j] - u[i]) ** 2, axis=1))
    assert np.abs(d1 - ref).max() <= 1e-12 * ref.max()
    assert np.abs(d2 - ref).max() <= 1e-12 * ref.max()


@pytest.mark.parametrize("n_pairs", [16385, N_PAIRS])
def test_jax_md_space_distances(pairs, n_pairs):
    x, i, j, u = pairs
    i, j = i[:n_pairs], j[:n_pairs]
    displacement, _ = space.free()
    metric = space.map_bond(space.canonicalize_displacement_or_metric(displacement))
    y = jnp.asarray(x + u)
    d = np.asarray(jax.jit(lambda y: metric(y[i], y[j]))(y))
    ref = _reference(x, i, j, u)
    assert d.dtype == np.float64
    assert np.abs(d - ref).max() <= 1e-12 * ref.max()
