"""Alignment penalty (closed form vs the explicit expectation) and the penalty schedule."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bicl.solvers.alignment import alignment_penalty, penalty_schedule

SETTINGS = settings(max_examples=50, deadline=None)

_penalty = jax.jit(alignment_penalty)
_schedule = jax.jit(penalty_schedule, static_argnames=())


def explicit_expectation(probs: np.ndarray, y: int) -> float:
    """E_{yhat ~ probs} ||e(y) - e(yhat)||^2 with one-hot e, summed term by term."""
    n_opt = len(probs)
    e = np.eye(n_opt)
    return float(sum(probs[k] * np.sum((e[y] - e[k]) ** 2) for k in range(n_opt)))


@st.composite
def distribution(draw, n_opt=None):
    n_opt = n_opt or draw(st.integers(2, 7))
    w = draw(st.lists(st.floats(0.0, 1.0), min_size=n_opt, max_size=n_opt))
    w = np.asarray(w) + 1e-3
    return (w / w.sum()).astype(np.float32)


@SETTINGS
@given(distribution(), st.data())
def test_closed_form_equals_explicit_expectation(probs, data):
    y = data.draw(st.integers(0, len(probs) - 1))
    got = float(_penalty(jnp.asarray(probs), jnp.asarray(y)))
    assert got == pytest.approx(explicit_expectation(probs, y), rel=1e-5, abs=1e-6)
    assert got == pytest.approx(2.0 * (1.0 - probs[y]), rel=1e-6, abs=1e-6)


@SETTINGS
@given(st.lists(distribution(5), min_size=1, max_size=6), st.data())
def test_batched_per_robot(rows, data):
    probs = np.stack(rows)
    y = np.asarray(data.draw(st.lists(st.integers(0, 4), min_size=len(rows), max_size=len(rows))))
    got = np.asarray(alignment_penalty(jnp.asarray(probs), jnp.asarray(y)))
    want = [explicit_expectation(p, int(k)) for p, k in zip(probs, y, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # vmapped over a leading batch axis equals the plain broadcast call
    vm = jax.vmap(alignment_penalty)(jnp.asarray(probs)[None], jnp.asarray(y)[None])[0]
    np.testing.assert_allclose(vm, got, rtol=1e-6)


def test_penalty_extremes():
    one_hot = jnp.asarray([0.0, 1.0, 0.0])
    assert float(alignment_penalty(one_hot, jnp.asarray(1))) == 0.0  # agrees: no penalty
    assert float(alignment_penalty(one_hot, jnp.asarray(2))) == 2.0  # disagrees: the maximum


def test_schedule_zero_c_is_zero_everywhere():
    for k in (0, 1, 2999, 3000, 10**6):
        assert float(penalty_schedule(k, 0.0)) == 0.0


@SETTINGS
@given(
    st.floats(0.0, 100.0),
    st.floats(1e-4, 1e-1),
    st.floats(0.0, 10_000.0),
    st.integers(0, 20_000),
)
def test_schedule_closed_form(c, rate, h, k):
    got = float(penalty_schedule(k, c, penalty_rate=rate, h=h))
    z = rate * (k - h)
    want = c / (1.0 + math.exp(-z)) if z > -700 else 0.0
    assert got == pytest.approx(want, rel=1e-4, abs=1e-6)  # float32 k - h
    assert float(penalty_schedule(h, c, penalty_rate=rate, h=h)) == pytest.approx(c / 2, rel=1e-6)


def test_schedule_paper_defaults():
    assert float(penalty_schedule(3000, 10.0)) == pytest.approx(5.0)
    assert float(penalty_schedule(0, 10.0)) == pytest.approx(10.0 / (1 + math.exp(6.0)), rel=1e-5)
    ks = jnp.arange(0, 10_000, 500)
    vals = np.asarray(jax.vmap(lambda k: penalty_schedule(k, 10.0))(ks))
    assert np.all(np.diff(vals) > 0) and vals[-1] < 10.0  # increasing, bounded by c
    # traced under jit equals eager
    assert float(_schedule(1234, 5.0)) == pytest.approx(float(penalty_schedule(1234, 5.0)))
