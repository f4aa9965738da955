"""Parameter validation: every route and graph parameter, the graph JSON loader and the CLI refuse
booleans, NaN, infinities, strings, wrong shapes and wrong types with one line naming the
parameter (``InvalidParamError`` in the API, exit 2 on the command line), and write nothing.
Valid spellings of one value (``2``, ``2.0``, ``np.float32(2.0)``) still build equal tasks."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.cli import main
from bicl.errors import InvalidParamError
from bicl.tasks.graph import (
    GRAPH_DEFAULTS,
    GRAPH_REQUIRED,
    GraphFormatError,
    frozen_text,
    load_graph,
)
from bicl.tasks.params import INF_WORDS, INT32_MAX, bool_matrix, int_table, integer, matrix, number
from bicl.tasks.route.env import ROUTE_DEFAULTS

ROUTE = "route/N3_M3"
GRAPH = "graph/dense_3_5/0"
GRAPH_SPEC = json.loads(frozen_text("dense_3_5/0"))  # 5 nodes, 7 edges, start 4, goal 2, 3 robots
N_NODES, N_EDGES = GRAPH_SPEC["n_nodes"], len(GRAPH_SPEC["edges"])

FUZZ = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def assert_refused(err: BaseException, *names: str) -> None:
    """A one-line message naming every one of ``names``, with no exception chaining shown."""
    msg = str(err)
    assert isinstance(err, InvalidParamError)
    assert msg and len(msg.splitlines()) == 1, msg
    for name in names:
        assert name in msg, (name, msg)
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__)


# ---------------------------------------------------------------------------------------------
# bad values. Each *_py strategy draws plain Python (JSON-representable) values, so the JSON
# loader fuzz can reuse it; numpy adds numpy and JAX values of the same kinds.

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
nan = st.sampled_from([math.nan, -math.nan])
np_nan = st.sampled_from([np.float64("nan"), np.float32("nan"), np.array(math.nan)])
non_inf_text = st.text(max_size=6).filter(lambda s: s.lower() not in INF_WORDS)
numeric_text = st.sampled_from(["3", "2.0", "1e3", " 1", "-0", "nan", "NaN", "true", "[1]"])
inf_text = st.sampled_from(["inf", "-inf", "Infinity"])  # strings: refused where inf is
small_dict = st.dictionaries(st.text(max_size=3), st.integers(-3, 3), max_size=2)


def scalar_junk_py(*, none: bool = True, inf_words: bool = True) -> st.SearchStrategy:
    """Not a number at all: bools, NaN, strings, dicts, lists (and None unless it is allowed)."""
    parts = [
        st.booleans(),
        nan,
        non_inf_text,
        numeric_text,
        small_dict,
        st.lists(finite, max_size=3),
        st.lists(st.lists(st.integers(0, 2), max_size=2), min_size=1, max_size=2),
    ]
    if none:
        parts.append(st.none())
    if inf_words:
        parts.append(inf_text)
    return st.one_of(parts)


np_scalar_junk = st.one_of(
    np_nan,
    st.sampled_from(
        [np.bool_(True), np.array(False), np.array([2.0]), np.zeros((2, 2)), jnp.ones(2)]
    ),
    st.sampled_from([1 + 2j, np.complex64(1.0), object(), b"3", {1.0}]),
)
infinities = st.sampled_from([math.inf, -math.inf, 10**400, -(10**400)])
np_infinities = st.sampled_from([np.float32(math.inf), np.float64(-math.inf), jnp.inf])
fractions = finite.filter(lambda x: not x.is_integer())


def number_py(*, below=None, above=None, outside=None, inf=True, none=True, inf_words=True):
    """Bad values for a number parameter: junk, infinities (``inf``), and numbers ``<= below``,
    ``>= above`` or for which ``outside(x)`` is true."""
    parts = [scalar_junk_py(none=none, inf_words=inf_words)]
    if inf:
        parts.append(infinities)
    if below is not None:
        parts.append(st.floats(max_value=below, allow_nan=False))
    if above is not None:
        parts.append(st.floats(min_value=above, allow_nan=False))
    if outside is not None:
        parts.append(st.floats(allow_nan=False).filter(outside))
    return st.one_of(parts)


def integer_py(*, low: int, high: int | None = None, none: bool = True):
    """Bad values for an integer parameter: junk, infinities, fractions, ints out of range."""
    parts = [scalar_junk_py(none=none), infinities, fractions, st.integers(max_value=low - 1)]
    if high is not None:
        parts.append(st.integers(min_value=high + 1))
    return st.one_of(parts)


def number_np(py: st.SearchStrategy, *, inf: bool = True) -> st.SearchStrategy:
    return st.one_of(py, np_scalar_junk, np_infinities) if inf else st.one_of(py, np_scalar_junk)


# entries that belong in no table of numbers
bad_entry_py = st.one_of(
    st.booleans(), nan, st.none(), non_inf_text, inf_text, small_dict, st.lists(finite, max_size=2)
)


@st.composite
def table_with_bad_entry(draw, base: list, entry: st.SearchStrategy) -> list:
    """``base`` (a list of rows, or a flat list) with one entry replaced by a draw of ``entry``."""
    out = json.loads(json.dumps(base))  # a deep copy
    i = draw(st.integers(0, len(out) - 1))
    if isinstance(out[i], list):
        out[i][draw(st.integers(0, len(out[i]) - 1))] = draw(entry)
    else:
        out[i] = draw(entry)
    return out


def table_py(
    base: list, width: int, *, entry: st.SearchStrategy, empty_ok: bool
) -> st.SearchStrategy:
    """Bad values for a table of rows of ``width`` entries similar to ``base``: not a list, rows
    of the wrong length (ragged lists included), a flat list, one bad entry, too deep."""
    row_any = st.lists(st.integers(0, 3), max_size=6)
    parts = [
        st.one_of(st.booleans(), finite, st.integers(), nan, non_inf_text, small_dict),
        st.lists(row_any, min_size=1, max_size=4).filter(
            lambda rows: any(len(r) != width for r in rows)
        ),
        st.lists(st.integers(0, 3), min_size=1, max_size=6),  # flat
        table_with_bad_entry(base, entry),
        st.just([base]),  # one level too deep
    ]
    if not empty_ok:
        parts.append(st.just([]))
    return st.one_of(parts)


def np_tables(shape_bad: list[tuple[int, ...]], good_shape: tuple[int, ...]) -> st.SearchStrategy:
    """numpy/JAX arrays of a wrong shape, and bool or string arrays of the right one."""
    arrays = [np.ones(s) for s in shape_bad] + [
        np.ones(good_shape, bool),
        np.full(good_shape, "1"),
        np.full(good_shape, np.nan),
        jnp.ones(shape_bad[0]),
    ]
    return st.sampled_from(arrays)


def comm_graph_py(n: int) -> st.SearchStrategy:
    """Bad ``comm_graph`` values for ``n`` robots: not an n x n matrix, or entries not 0/1."""
    good = np.eye(n, dtype=int).tolist()
    shapes = st.tuples(st.integers(0, 4), st.integers(0, 4)).filter(lambda s: s != (n, n))
    not_bit = st.one_of(
        st.integers().filter(lambda v: v not in (0, 1)),
        finite.filter(lambda v: v not in (0.0, 1.0)),
        nan,
        infinities,
        st.none(),
        non_inf_text,
        st.lists(st.integers(0, 1), min_size=1, max_size=2),
    )
    return st.one_of(
        st.one_of(st.booleans(), st.integers(0, 1), finite, non_inf_text, small_dict),
        shapes.map(lambda s: [[0] * s[1] for _ in range(s[0])]),
        st.lists(st.lists(st.integers(0, 1), max_size=5), min_size=1, max_size=4).filter(
            lambda rows: len(rows) != n or any(len(r) != n for r in rows)
        ),
        table_with_bad_entry(good, not_bit),
    )


def comm_graph_np(n: int) -> st.SearchStrategy:
    bad = [
        np.zeros((n, n + 1)),
        np.zeros((n, n, 1)),
        np.zeros(n),
        np.full((n, n), 2),
        jnp.eye(n + 1),
    ]
    return st.one_of(comm_graph_py(n), st.sampled_from(bad))


ZONES = ROUTE_DEFAULTS["zones"]

ROUTE_BAD_PY = {
    "n_robots": integer_py(low=1, high=INT32_MAX),
    "max_steps": integer_py(low=1, high=INT32_MAX),
    "length": number_py(below=0.0),
    "v_max": number_py(below=0.0),
    "beta": number_py(outside=lambda x: not 0.0 < x < 1.0),
    "delta": number_py(),
    "goal_bonus": number_py(),
    "start_spread": number_py(outside=lambda x: not 0.0 <= x <= 30.0),
    "shaping_coef": number_py(),
    # infinity (and its spellings as strings) is a valid sensing radius; -inf is not
    "sensing_radius": st.one_of(
        number_py(below=-1e-300, inf=False, inf_words=False), st.sampled_from([-math.inf, "-inf"])
    ),
    "zones": st.one_of(
        table_py(ZONES, 4, entry=bad_entry_py | infinities, empty_ok=True),
        st.just(None),
        st.just([[5.0, 4.0, 3.0, 1.0]]),  # start > end
        st.just([[1.0, 2.0, 3.0, -1.0]]),  # negative peak
    ),
    "comm_graph": comm_graph_py(3),
    "comm_neighbours": integer_py(low=0, high=2, none=False),  # None = no ring network
    "reward_scale": number_py(below=0.0),
    # a switch: true or false only, not 0/1 or "true"
    "zone_features": st.one_of(
        st.integers(), finite, nan, non_inf_text, small_dict, st.none(), st.lists(st.booleans())
    ),
}
ROUTE_BAD = {
    **{
        k: number_np(v)
        for k, v in ROUTE_BAD_PY.items()
        if k not in ("zones", "comm_graph", "zone_features")
    },
    "zone_features": st.one_of(
        ROUTE_BAD_PY["zone_features"],
        st.sampled_from([np.array(False), np.array([True]), np.float32(1.0), 1 + 2j, b"1"]),
    ),
    "sensing_radius": st.one_of(ROUTE_BAD_PY["sensing_radius"], np_scalar_junk),
    "zones": st.one_of(ROUTE_BAD_PY["zones"], np_tables([(4,), (2, 3), (1, 4, 1), (3, 5)], (3, 4))),
    "comm_graph": comm_graph_np(3),
}

int_entry_py = st.one_of(bad_entry_py, fractions, infinities, st.just(10**30))
GRAPH_BAD_PY = {
    "n_nodes": integer_py(low=2, high=INT32_MAX),
    "edges": table_py(GRAPH_SPEC["edges"], 2, entry=int_entry_py, empty_ok=False),
    "edge_cost": st.one_of(
        st.one_of(st.booleans(), finite, nan, non_inf_text, small_dict, st.none()),
        table_with_bad_entry(GRAPH_SPEC["edge_cost"], bad_entry_py | infinities),
        st.lists(st.floats(min_value=0.5, max_value=9), max_size=10).filter(
            lambda c: len(c) != N_EDGES
        ),
        st.just([GRAPH_SPEC["edge_cost"]]),  # a table, not a list
        table_with_bad_entry(GRAPH_SPEC["edge_cost"], st.floats(max_value=0.0)),
    ),
    "guardable": st.one_of(
        table_py(GRAPH_SPEC["guardable"], 2, entry=int_entry_py, empty_ok=True),
        st.just([[1]]),
        st.just(None),
    ),
    "start": st.one_of(integer_py(low=0), st.integers(min_value=N_NODES), st.just(2)),  # 2 = goal
    "goal": st.one_of(integer_py(low=0), st.integers(min_value=N_NODES), st.just(4)),  # 4 = start
    "n_robots": integer_py(low=1, high=INT32_MAX),
    "alpha_star": number_py(outside=lambda x: not 0.0 < x <= 1.0),
    "delta": number_py(below=-1e-300),
    "goal_bonus": number_py(),
    "max_steps": integer_py(low=1, high=INT32_MAX, none=False),  # None = 3 * n_nodes
    "sensing_hops": st.one_of(
        number_py(below=-1e-300, inf=False, inf_words=False), st.sampled_from([-math.inf, "-inf"])
    ),
    "comm_graph": comm_graph_py(3),
    "comm_neighbours": integer_py(low=0, high=2, none=False),
    "shaping_coef": number_py(),
    "reward_scale": number_py(below=0.0),
}
GRAPH_BAD = {
    **{k: number_np(v) for k, v in GRAPH_BAD_PY.items()},
    "edges": st.one_of(GRAPH_BAD_PY["edges"], np_tables([(N_EDGES,), (N_EDGES, 3)], (N_EDGES, 2))),
    "guardable": st.one_of(
        GRAPH_BAD_PY["guardable"],
        np_tables([(4,), (3, 3)], (3, 2)),
        st.just(np.zeros((N_NODES, N_EDGES + 1), bool)),  # a bool matrix of the wrong shape
    ),
    "sensing_hops": st.one_of(GRAPH_BAD_PY["sensing_hops"], np_scalar_junk),
    "comm_graph": comm_graph_np(3),
}


def test_every_parameter_is_fuzzed():
    assert set(ROUTE_BAD) == set(ROUTE_BAD_PY) == set(ROUTE_DEFAULTS)
    assert set(GRAPH_BAD) == set(GRAPH_BAD_PY) == {*GRAPH_REQUIRED, *GRAPH_DEFAULTS}


# ---------------------------------------------------------------------------------------------
# the API


@pytest.mark.parametrize("key", sorted(ROUTE_BAD))
@FUZZ
@given(data=st.data())
def test_route_refuses_bad_values(key, data):
    bad = data.draw(ROUTE_BAD[key], label=key)
    with pytest.raises(InvalidParamError) as err:
        bicl.make(ROUTE, **{key: bad})
    assert_refused(err.value, key)


@pytest.mark.parametrize("key", sorted(GRAPH_BAD))
@FUZZ
@given(data=st.data())
def test_graph_refuses_bad_values(key, data):
    bad = data.draw(GRAPH_BAD[key], label=key)
    with pytest.raises(GraphFormatError) as err:
        bicl.make(GRAPH, **{key: bad})
    assert_refused(err.value, key, GRAPH)


def test_graph_make_refuses_bad_values_without_a_file():
    spec = {k: v for k, v in GRAPH_SPEC.items() if k != "meta"}
    bicl.make("graph", **spec)  # valid
    for key, bad in [("edge_cost", "5, 10"), ("guardable", [[1]]), ("comm_graph", [[0, 1]])]:
        with pytest.raises(GraphFormatError) as err:
            bicl.make("graph", **{**spec, key: bad})
        assert_refused(err.value, key)


@pytest.mark.parametrize("path", [0, 1, True, 2.5, ["g.json"]])  # None = no file
def test_graph_path_must_be_a_file_name(path):
    with pytest.raises(GraphFormatError) as err:
        bicl.make("graph", path=path)
    assert_refused(err.value, "path")


# ---------------------------------------------------------------------------------------------
# the graph JSON loader


@pytest.fixture
def graph_file(tmp_path):
    return tmp_path / "g.json"


def _load_refused(path, *names: str) -> None:
    with pytest.raises(GraphFormatError) as err:
        load_graph(path)
    assert_refused(err.value, str(path), *names)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # nothing written


@pytest.mark.parametrize("key", sorted(GRAPH_BAD_PY))
@FUZZ
@given(data=st.data())
def test_graph_file_with_a_malformed_value(graph_file, key, data):
    bad = data.draw(GRAPH_BAD_PY[key], label=key)
    graph_file.write_text(json.dumps({**GRAPH_SPEC, key: bad}))
    _load_refused(graph_file, key)


@pytest.mark.parametrize(
    "key, bad",
    [
        ("guardable", [[1]]),
        ("guardable", [[0, 0, 1]]),
        ("guardable", [[0, "1"]]),
        ("guardable", [[0, True]]),
        ("edge_cost", "5, 10, 3, 2, 7, 1, 5"),
        ("edge_cost", [5, 10, 3, 2, 7, 1, "5"]),
        ("edge_cost", [5, 10, 3, 2, 7, 1, math.nan]),
        ("edges", [[0, 1], [0]]),
        ("comm_graph", [[0, 1], [1, 0]]),
        ("comm_graph", [[0, 1, 0], [1, 0], [0, 1, 0]]),
        ("comm_graph", [[0, 1, 0], [1, 0, 1], [0, 2, 0]]),
        ("comm_graph", "[[0, 1], [1, 0]]"),
        ("n_robots", True),
        ("n_nodes", "5"),
        ("max_steps", 1e400),  # JSON writes Infinity
        ("sensing_hops", "infinite"),
        ("alpha_star", math.nan),  # JSON writes NaN
    ],
)
def test_graph_file_named_malformed_values(graph_file, key, bad):
    graph_file.write_text(json.dumps({**GRAPH_SPEC, key: bad}))
    _load_refused(graph_file, key)


GOOD_TEXT = frozen_text("dense_3_5/0")
garbage_text = st.one_of(
    st.integers(0, GOOD_TEXT.rindex("}") - 1).map(lambda k: GOOD_TEXT[:k]),  # truncated
    st.text(max_size=40),
    st.integers(1, 3000).map(lambda k: "[" * k + "]" * k),  # deeply nested
    st.integers(1, 3000).map(lambda k: "[" * k),
    st.sampled_from(["null", "[1, 2]", '"graph"', "3", "{}", '{"n_nodes": 5}', "NaN"]),
    st.builds(lambda k: GOOD_TEXT.replace('"edges":', f'"edges": {k},', 1), st.text(max_size=5)),
)


@FUZZ
@given(text=garbage_text)
def test_graph_file_garbage_text(graph_file, text):
    graph_file.write_text(text, encoding="utf-8")
    _load_refused(graph_file)


@FUZZ
@given(blob=st.binary(max_size=40))
def test_graph_file_garbage_bytes(graph_file, blob):
    graph_file.write_bytes(blob)
    _load_refused(graph_file)


def test_graph_file_not_utf8(graph_file):
    graph_file.write_bytes(GOOD_TEXT.encode("utf-16"))
    _load_refused(graph_file)


# ---------------------------------------------------------------------------------------------
# the command line


@pytest.mark.parametrize(
    "setting, key",
    [
        ("v_max=true", "v_max"),
        ("v_max=NaN", "v_max"),
        ("v_max=Infinity", "v_max"),
        ('v_max="3"', "v_max"),
        ("v_max=fast", "v_max"),
        ("n_robots=2.5", "n_robots"),
        ("zones=[[1,2],[3,4,5,6]]", "zones"),
        ("zones=[[1,2,3,true]]", "zones"),
        ("comm_graph=[[0,1]]", "comm_graph"),
        ("sensing_radius=-Infinity", "sensing_radius"),
    ],
)
def test_cli_reference_refuses_bad_set(capsys, setting, key):
    assert main(["reference", ROUTE, "--set", setting]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err.startswith(f"bicl: error: {key}") and out.err.count("\n") == 1, out.err


def test_cli_reference_refuses_bad_graph_set(capsys):
    assert main(["reference", GRAPH, "--set", "guardable=[[1]]"]) == 2
    err = capsys.readouterr().err
    assert "guardable" in err and err.count("\n") == 1


def test_cli_train_refuses_nan_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["train", "--env", ROUTE, "--set", "v_max=NaN", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bicl: error: v_max must be a number, got nan") and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# valid values: every spelling of one value builds the same task


def assert_same_env(a, b) -> None:
    """Equal pytree structure (static fields included), leaves of equal dtype and value."""
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and np.array_equal(x, y)
    for field in ("n_robots", "max_steps", "reward_scale"):
        va, vb = getattr(a.params, field), getattr(b.params, field)
        assert type(va) is type(vb) and va == vb


@pytest.mark.parametrize(
    "key, values",
    [
        (
            "v_max",
            [2, 2.0, np.float32(2.0), np.float64(2.0), np.int64(2), np.array(2.0), jnp.array(2.0)],
        ),
        ("n_robots", [4, 4.0, np.int32(4), np.float32(4.0), np.array(4)]),
        ("max_steps", [50, 50.0, np.uint16(50)]),
        ("sensing_radius", [math.inf, np.float32(math.inf), "inf", "Infinity", jnp.inf]),
        ("sensing_radius", [0, 0.0, np.float32(0.0), -0.0]),
        (
            "zones",
            [
                [[1, 2, 3, 4]],
                ((1.0, 2.0, 3.0, 4.0),),
                np.array([[1, 2, 3, 4]]),
                jnp.array([[1.0, 2, 3, 4]]),
            ],
        ),
        ("zones", [[], (), np.zeros((0, 4))]),
        (
            "comm_graph",
            [
                [[0, 1, 0], [1, 0, 1], [0, 1, 0]],
                [[False, True, False], [True, False, True], [False, True, False]],
                [[0.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 0.0]],
                np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], bool),
                jnp.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]]),
            ],
        ),
        ("reward_scale", [0.25, np.float32(0.25)]),
    ],
)
def test_route_valid_spellings_agree(key, values):
    envs = [bicl.make(ROUTE, **{key: v}) for v in values]
    for env in envs[1:]:
        assert_same_env(envs[0], env)


def test_route_valid_values_keep_their_meaning():
    env = bicl.make(ROUTE, v_max=2)
    assert env.params.v_max == 2.0 and type(env.params.v_max) is float
    assert bicl.make(ROUTE, sensing_radius=math.inf).params.sensing_radius == math.inf
    assert bicl.make(ROUTE, sensing_radius="inf").params.sensing_radius == math.inf
    assert bicl.make(ROUTE, comm_graph=None).params.comm_graph is None
    assert bicl.make(ROUTE, zones=[]).n_zones == 0
    assert bicl.make(ROUTE, delta=-1.0).params.delta == -1.0  # route allows any finite delta
    # the preset's network, given as a neighbour count or as the matrix it stands for
    assert_same_env(bicl.make(ROUTE), bicl.make(ROUTE, comm_neighbours=1))
    ring = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
    assert_same_env(bicl.make(ROUTE), bicl.make(ROUTE, comm_graph=ring))


@pytest.mark.parametrize(
    "key, values",
    [
        ("sensing_hops", [math.inf, "inf", np.float32(math.inf)]),
        ("sensing_hops", [2, 2.0, np.int8(2)]),
        ("alpha_star", [0.5, np.float32(0.5), jnp.asarray(0.5, jnp.float32)]),
        ("max_steps", [None, 15, 15.0]),  # None = 3 * n_nodes
        ("n_robots", [2, 2.0, np.int64(2)]),
        ("start", [0, 0.0, np.int32(0)]),
        ("edge_cost", [[5, 10, 3, 2, 7, 1, 5], np.array([5.0, 10, 3, 2, 7, 1, 5], np.float32)]),
        (
            "guardable",
            [[[0, 0], [3, 6]], [[0.0, 0.0], [3.0, 6.0]], np.array([[0, 0], [3, 6]])],
        ),
        ("guardable", [[], np.zeros((N_NODES, N_EDGES), bool)]),
        (
            "comm_graph",
            [[[1, 1, 0]] * 3, [[True, True, False]] * 3, np.array([[1, 1, 0]] * 3, bool)],
        ),
    ],
)
def test_graph_valid_spellings_agree(key, values):
    envs = [bicl.make(GRAPH, **{key: v}) for v in values]
    for env in envs[1:]:
        assert_same_env(envs[0], env)
    assert bicl.make(GRAPH, comm_graph=None).params.comm_graph is None
    assert bicl.make(GRAPH, max_steps=None).max_steps == 3 * N_NODES


# ---------------------------------------------------------------------------------------------
# the validators themselves


@given(x=finite)
def test_number_returns_the_same_float(x):
    for v in (x, np.float64(x), np.array(x)):
        assert number("x", v) == x and type(number("x", v)) is float


@given(x=st.integers(-(2**62), 2**62))
def test_integer_is_exact(x):
    assert integer("k", x) == x and integer("k", np.int64(x)) == x and type(integer("k", x)) is int


def test_validators_raise_the_given_error_class():
    cases = [
        lambda e: number("a", True, error=e),
        lambda e: integer("b", 1.5, error=e),
        lambda e: matrix("c", [[1, 2]], (None, 3), error=e),
        lambda e: int_table("d", [[1]], 2, error=e),
        lambda e: bool_matrix("e", [[2]], (1, 1), error=e),
    ]
    for name, make in zip("abcde", cases, strict=True):
        with pytest.raises(GraphFormatError) as err:
            make(GraphFormatError)
        assert_refused(err.value, name)
        with pytest.raises(InvalidParamError) as err:
            make(InvalidParamError)
        assert type(err.value) is InvalidParamError


def test_validator_bounds_and_messages():
    assert number("r", math.inf, low=0, allow_inf=True) == math.inf
    with pytest.raises(InvalidParamError, match=r"^p must be in \(0, 1\], got 0.0$"):
        number("p", 0, low=0, high=1, low_inclusive=False)
    with pytest.raises(InvalidParamError, match=r"^q must be a finite number >= 0, got inf$"):
        number("q", math.inf, low=0)
    with pytest.raises(InvalidParamError, match=r"^k must be >= 1, got 0$"):
        integer("k", 0, low=1)
    assert matrix("z", [], (None, 4)).shape == (0, 4)
    assert int_table("t", [], 2).shape == (0, 2) and int_table("t", [], 2).dtype == np.int64
    assert bool_matrix("g", [[1, 0]], (1, 2)).tolist() == [[True, False]]
    with pytest.raises(
        InvalidParamError, match=r"z must hold finite numbers only, got inf at \[0\]\[1\]"
    ):
        matrix("z", [[1, math.inf]], (None, 2))
    assert matrix("z", [[1, math.inf]], (None, 2), allow_inf=True)[0, 1] == math.inf
