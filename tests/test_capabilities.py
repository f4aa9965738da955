"""The task protocol's optional capabilities (``docs/protocol.md``): each a small protocol of its
own, found by the members a task defines; the Environment base defines none of them; the
built-in tasks' drawing and NumPy reference are found by their class; a user task's own
methods win."""

from __future__ import annotations

import pathlib

import jax
import pytest

import bicl
from bicl.analysis.throughput import reference_env
from bicl.experiments.plots import plot_execution
from bicl.tasks.graph.reference import NumpyGraphEnv
from bicl.tasks.protocol import (
    Drawable,
    Environment,
    ExactSolvable,
    NaiveTeam,
    NumpyReference,
    Paddable,
    dynamics_only,
    exact_guard_env,
    exact_space,
    guard_value_bound,
    naive_options,
    padded_to,
)
from bicl.tasks.route.env import RouteEnv
from bicl.tasks.route.reference import NumpyRouteEnv

CAPABILITIES = (NaiveTeam, ExactSolvable, Drawable, NumpyReference, Paddable)
OPTIONAL = ("exact_guard_env", "guard_value_bound", "dynamics_only")
CORRIDOR = pathlib.Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"


def corridor():
    return bicl.make(f"{CORRIDOR}:make_corridor")


def test_the_base_defines_no_capability():
    members = {m for cap in CAPABILITIES for m in dir(cap) if not m.startswith("_")}
    members |= set(OPTIONAL)
    assert members & set(dir(Environment)) == set()
    assert {"n_naive_options", "exact_space", "plot_execution", "reference_env"} <= members


def test_builtin_tasks_have_theirs():
    route, graph = bicl.make("route/N3_M3"), bicl.make("graph/dense_3_5/0")
    assert [isinstance(route, c) for c in CAPABILITIES] == [True, True, False, False, False]
    assert [isinstance(graph, c) for c in CAPABILITIES] == [True, True, False, False, True]
    assert naive_options(route) == route.n_naive_options > 0
    assert exact_space(graph) is not None
    assert type(exact_guard_env(graph)).__name__ == "RelevantGuardsGraph"
    assert dynamics_only(route) == route.dynamics_only()
    # the tools find the built-in tasks' NumPy references by class; the graph task's smaller
    # guard twin has none (the reference steps the plain graph task)
    assert type(reference_env(route, seed=1)) is NumpyRouteEnv
    assert type(reference_env(graph)) is NumpyGraphEnv
    assert reference_env(exact_guard_env(graph)) is None


def test_a_task_without_capabilities_gets_the_defaults(tmp_path):
    env = corridor()
    assert not any(isinstance(env, c) for c in CAPABILITIES)
    assert naive_options(env) == 0 and exact_space(env) is None
    assert exact_guard_env(env) is env and dynamics_only(env) is env
    assert guard_value_bound(env, env.reset(jax.random.PRNGKey(0)), None) is None
    assert padded_to(env, [env]) is env
    assert reference_env(env) is None
    assert plot_execution(env, None, tmp_path / "x.png", "t") is None
    assert not (tmp_path / "x.png").exists()


def test_a_tasks_own_methods_win_and_subclasses_inherit_the_builtin_lookup(tmp_path):
    base = type(corridor())
    calls = []

    class Drawn(base):
        def plot_execution(self, rollout, path, title):
            calls.append((rollout, path, title))
            return "my drawing"

        def reference_env(self, seed=0):
            return ("mine", seed)

    env = Drawn(**{f: getattr(corridor(), f) for f in corridor().__dataclass_fields__})
    assert isinstance(env, Drawable) and isinstance(env, NumpyReference)
    assert plot_execution(env, "ro", tmp_path / "p.png", "t") == "my drawing"
    assert calls == [("ro", tmp_path / "p.png", "t")]
    assert reference_env(env, seed=3) == ("mine", 3)

    class MyRoute(RouteEnv):
        pass

    route = bicl.make("route/N3_M3")
    mine = MyRoute(params=route.params)
    assert type(reference_env(mine)) is NumpyRouteEnv


@pytest.mark.parametrize("cap", CAPABILITIES)
def test_each_capability_is_small(cap):
    assert 1 <= len([m for m in dir(cap) if not m.startswith("_")]) <= 2
