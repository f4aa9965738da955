"""``bicl compare`` (issue 15, item 1): the executability check on hand-built plans and as a
property, the reward bookkeeping against plain sums, and the command end to end on a tiny run
(its numbers checked by replaying both episodes through ``bicl.tasks.protocol.step``)."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bicl.analysis.compare import (
    compare_rewards,
    describe_robot,
    executability,
    format_value,
    robot_leaves,
)
from bicl.cli import main
from bicl.tasks.protocol import step
from bicl.tasks.registry import make
from bicl.tasks.route.env import RouteEnv, RouteState

ENV = "route/N3_M3"
TINY = {
    "n_envs": 2,
    "eval_every": 4,
    "warmup": 16,
    "batch_size": 16,
    "eval_episodes": 2,
    "reference": False,
}

# --------------------------------------------------------------------------------------------
# executability on hand-built plans


def test_a_repeated_observation_with_another_move_is_a_collision():
    # robot 1 sees [0, 1] at steps 0 and 2 but must move 1 then 0; robot 0 never repeats
    obs = np.array(
        [
            [[0.0, 0.0], [0.0, 1.0]],
            [[1.0, 0.0], [0.5, 1.0]],
            [[2.0, 0.0], [0.0, 1.0]],
        ]
    )
    x = np.array([[1, 1], [1, 1], [1, 0]])
    y = np.array([[0, 2], [0, 0], [0, 2]])
    res = executability(obs, x, y)
    assert not res.executable and res.robot_steps == 6
    (c,) = res.collisions
    assert (c.robot, c.steps, c.moves, c.guards, c.differs) == (1, (0, 2), (1, 0), (2, 2), "move")
    assert c.describe() == "robot 1, steps 0 and 2: move 1 vs 0"
    assert (
        res.summary() == "executable from local observations: no, 1 collisions over 6 robot-steps"
    )
    # the same observations with the same action there: nothing to tell apart
    x_ok = x.copy()
    x_ok[2, 1] = 1
    ok = executability(obs, x_ok, y)
    assert ok.executable and ok.collisions == ()
    assert ok.to_dict() == {
        "executable": True,
        "n_collisions": 0,
        "robot_steps": 6,
        "collisions": [],
    }


def test_guard_collisions_and_the_guard_inputs():
    obs = np.zeros((2, 1, 3))  # one robot seeing the same thing twice
    x = np.array([[0.5], [0.5]])
    y = np.array([[1], [0]])
    (c,) = executability(obs, x, y).collisions
    assert c.differs == "guard" and c.describe() == "robot 0, steps 0 and 1: guard 1 vs 0"
    # a guard policy that also sees something that differs (e.g. a neighbour's move) can play it
    seen = np.array([[[0.0, 1.0]], [[0.0, 0.5]]])
    assert executability(obs, x, y, guard_obs=seen).executable
    # a different move and guard at one observation: both named
    (c,) = executability(obs, np.array([[0.5], [1.0]]), y).collisions
    assert c.differs == "move and guard"
    # -0.0 == 0.0: equal observations by value, as the policy's network sees them
    signed = np.array([[[0.0]], [[-0.0]]])
    assert not executability(signed, np.array([[1], [2]]), np.zeros((2, 1), int)).executable


@st.composite
def _plans(draw):
    steps = draw(st.integers(1, 8))
    n = draw(st.integers(1, 3))
    # distinct observations per robot: the step index in one entry, anything in the others
    noise = draw(
        st.lists(st.integers(0, 2), min_size=steps * n * 2, max_size=steps * n * 2).map(
            lambda v: np.asarray(v, float).reshape(steps, n, 2)
        )
    )
    obs = np.concatenate(
        [np.broadcast_to(np.arange(steps)[:, None, None], (steps, n, 1)), noise], 2
    )
    x = np.asarray(draw(st.lists(st.integers(0, 3), min_size=steps * n, max_size=steps * n)))
    y = np.asarray(draw(st.lists(st.integers(0, 3), min_size=steps * n, max_size=steps * n)))
    return obs, x.reshape(steps, n), y.reshape(steps, n)


@given(_plans(), st.data())
def test_distinct_observations_never_collide_and_a_changed_duplicate_always_does(plan, data):
    obs, x, y = plan
    steps, n = y.shape
    assert executability(obs, x, y).executable
    # append a copy of step t for robot i's observation with another move or guard
    t = data.draw(st.integers(0, steps - 1))
    i = data.draw(st.integers(0, n - 1))
    which = data.draw(st.sampled_from(["move", "guard"]))
    obs2 = np.concatenate([obs, obs[t : t + 1] + 100.0])  # others: a new observation
    obs2[-1, i] = obs[t, i]
    x2 = np.concatenate([x, x[t : t + 1]])
    y2 = np.concatenate([y, y[t : t + 1]])
    if which == "move":
        x2[-1, i] += 1
    else:
        y2[-1, i] += 1
    res = executability(obs2, x2, y2)
    assert [(c.robot, c.steps, c.differs) for c in res.collisions] == [(i, (t, steps), which)]
    assert res.robot_steps == (steps + 1) * n


# --------------------------------------------------------------------------------------------
# rewards and state descriptions


@given(
    st.lists(st.floats(-20, 20, width=32), max_size=12),
    st.lists(st.floats(-20, 20, width=32), min_size=1, max_size=12),
)
def test_cumulative_difference_is_the_difference_of_the_sums(a, b):
    cmp = compare_rewards(a, b)
    assert len(cmp.cum_diff) == max(len(a), len(b))
    assert cmp.total == pytest.approx(math.fsum(a) - math.fsum(b), abs=1e-9)
    for t in range(len(cmp.cum_diff)):  # a plain running sum, the shorter one over early
        expect = math.fsum(a[: t + 1]) - math.fsum(b[: t + 1])
        assert cmp.cum_diff[t] == pytest.approx(expect, abs=1e-9)
    peak = cmp.peak()
    assert peak[1] == pytest.approx(max(cmp.cum_diff))


def test_where_the_difference_opens_up():
    cmp = compare_rewards([-1, -1, -1, -1], [-1, -5, -1, -3])  # cumulative: 0, 4, 4, 6
    assert cmp.first_step() == 1 and cmp.half_step() == 1 and cmp.total == 6
    assert cmp.largest(2) == [(1, 4.0), (3, 2.0)]
    assert compare_rewards([-1, -1, -1], [-1, -2, -5]).half_step() == 2  # 0, 1, 5
    assert cmp.summary()["peak_difference"] == {"step": 3, "difference": 6.0}
    same = compare_rewards([-1, -2], [-1, -2])
    assert same.first_step() is None and same.half_step() is None and same.largest() == []


def test_robot_leaves_keep_only_per_robot_arrays():
    # three robots and three steps: the time-stacked step counter must not pass for a robot axis
    states = RouteState(pos=jnp.arange(9.0).reshape(3, 3), t=jnp.arange(3))
    leaves = robot_leaves(states, 3, batch_dims=1)
    assert list(leaves) == ["pos"] and leaves["pos"].shape == (3, 3)
    assert list(robot_leaves(RouteState(pos=jnp.zeros(3), t=jnp.zeros(())), 3)) == ["pos"]
    assert describe_robot(leaves, 1, 2) == "5"
    two = {"pos": np.array([[0.25, 1.0]]), "node": np.array([[3, 4]])}
    assert describe_robot(two, 0, 0) == "pos=0.25, node=3"
    assert format_value(np.float32(2.0)) == "2" and format_value([1, 2.5]) == "[1, 2.50]"


# --------------------------------------------------------------------------------------------
# the command on a tiny run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from bicl.experiments.runner import train

    out = tmp_path_factory.mktemp("cmp") / "run"
    train(ENV, out=out, seeds=2, episodes=8, config=TINY, progress=False)
    return out


def _replay(env, steps):
    """Sum of the rewards of a plain loop over ``step`` with the episode's moves and guards,
    the positions it visits and the observations before each step."""
    s = env.reset(jax.random.PRNGKey(0))
    total, where, obs = 0.0, [np.asarray(s.pos)], []
    for x, y in steps:
        obs.append(np.asarray(env.observe(s)))
        out = step(env, s, jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.int32))
        total += float(out.reward)
        s = out.next_state
        where.append(np.asarray(s.pos))
    return total, where, obs


def _count_collisions(obs, acts) -> int:
    """Pairs of steps showing a robot equal observations with another move or guard."""
    return sum(
        np.array_equal(obs[a][i], obs[b][i])
        and (acts[a][0][i] != acts[b][0][i] or acts[a][1][i] != acts[b][1][i])
        for i in range(len(acts[0][0]))
        for a in range(len(acts))
        for b in range(a + 1, len(acts))
    )


def test_compare_json_matches_a_plain_replay(run_dir, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", str(run_dir), "--run", "1", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (out / "plots" / "compare.png").stat().st_size > 0 and data["run"] == 1
    env = make(ENV)
    sides = {}
    for side in ("optimum", "learned"):
        acts = [
            (
                [r[side]["x"] for r in row["robots"]],
                [r[side]["y"] for r in row["robots"]],
            )
            for row in data["steps"]
            if row["robots"][0][side] is not None and "x" in row["robots"][0][side]
        ]
        total, where, obs = _replay(env, acts)
        # every step's and the final state's positions are the replay's
        shown = [
            [r[side]["where"] for r in row["robots"]]
            for row in data["steps"]
            if row["robots"][0][side] is not None
        ]
        assert shown == [[format_value(p) for p in pos] for pos in where]
        sides[side] = (total, len(acts))
        if side == "optimum":
            collisions = _count_collisions(obs, acts)
    assert data["optimum"]["return"] == pytest.approx(-28.38, abs=1e-2)  # docs/optimum.md
    assert sides["optimum"] == (pytest.approx(data["optimum"]["return"], abs=1e-4), 15)
    assert sides["learned"] == (
        pytest.approx(data["learned"]["return"], abs=1e-4),
        data["learned"]["steps"],
    )
    # greedy from a deterministic start: the one episode is run 1's T-Reward at the checkpoint
    t_reward = json.loads((run_dir / "summary.json").read_text())["runs"][1]["t_reward"]
    assert data["learned"]["return"] == pytest.approx(t_reward, abs=1e-3)
    diff = sides["optimum"][0] - sides["learned"][0]
    assert data["summary"]["cumulative_difference"] == pytest.approx(diff, abs=1e-4)
    last = [r for r in data["steps"] if "cumulative_difference" in r][-1]
    assert last["cumulative_difference"] == pytest.approx(diff, abs=1e-4)
    exe = data["executability"]
    assert exe["robot_steps"] == 15 * 3 and exe["n_collisions"] == len(exe["collisions"])
    assert exe["n_collisions"] == collisions and exe["executable"] == (collisions == 0)


def test_compare_table_and_a_task_without_optimum(run_dir, tmp_path, capsys, monkeypatch):
    out = tmp_path / "cmp"
    assert main(["compare", str(run_dir), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cum diff" in text and "executable from local observations: " in text
    assert "optimum (integer velocities 0..3) -28.38 in 15 steps" in text
    # the DP's plan collides on the ring, but another optimal plan does not (docs/quality.md)
    assert main(["compare", str(run_dir), "--out", str(out), "--executable"]) == 0
    text = capsys.readouterr().out
    learned = json.loads((run_dir / "summary.json").read_text())["runs"][0]["t_reward"]
    line = "best executable plan from local observations -28.38 in 14 steps: the observation "
    assert line + "costs 0.00, the learner leaves " in text
    leaves = float(text.split("the learner leaves ")[1].split()[0])
    assert leaves == pytest.approx(-28.38 - learned, abs=0.011)
    # a task that defines no exact_space: one line says so, the learned episode still prints
    monkeypatch.setattr(RouteEnv, "exact_space", lambda self: None)
    assert main(["compare", str(run_dir), "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["optimum"] is None and "no exact_space" in data["optimum_missing"]
    assert data["executability"] is None and data["learned"]["steps"] >= 1
    assert all(r["robots"][0]["optimum"] is None for r in data["steps"])
    assert main(["compare", str(run_dir), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "no exact optimum: " in text and "opt x" not in text


def test_compare_beyond_the_limits_uses_the_shipped_plan(run_dir, tmp_path, capsys, monkeypatch):
    import bicl.analysis.optimum as opt
    from bicl.errors import TooLargeError

    env = make(ENV)
    res = opt.exact_optimum(env)
    entry = {"name": ENV, "team_return": res.team_return, "plan": opt.plan_entry(res)}
    monkeypatch.setattr(opt, "_TABLE", {opt.params_digest(env): json.loads(json.dumps(entry))})
    out = tmp_path / "cmp"
    assert main(["compare", str(run_dir), "--out", str(out), "--json"]) == 0
    solved = json.loads(capsys.readouterr().out)

    def too_large(*a, **k):
        raise TooLargeError("too large here")

    monkeypatch.setattr(opt, "exact_optimum", too_large)
    monkeypatch.setattr(opt, "optimum_with_values", too_large)
    assert main(["compare", str(run_dir), "--out", str(out), "--json", "--executable"]) == 0
    data = json.loads(capsys.readouterr().out)
    for k in ("optimum", "summary", "executability", "steps"):
        assert data[k] == solved[k], k
    assert data["optimum_missing"] is None and data["best_executable"] is None
    assert "too large here" in data["best_executable_missing"]
    assert main(["compare", str(run_dir), "--out", str(out), "--executable"]) == 0
    assert "best executable plan: not searched (the optimum's plan is the shipped" in (
        capsys.readouterr().out
    )


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{tmp}/nope"], "does not exist"),
        (["{tmp}"], "is this a bicl run directory?"),
        (["{run}", "--run", "2"], "--run 2 is out of range: "),
        (["{run}", "--run", "-1"], "--run -1 is out of range: "),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    run_dir, tmp_path, capsys, argv, message
):
    before = sorted(p.name for p in run_dir.rglob("*"))
    args = [a.format(tmp=tmp_path, run=run_dir) for a in argv]
    assert main(["compare", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bicl: error: ") and message in err[0]
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []
    assert main(["compare", *args]) == 2  # nor into the default place
    capsys.readouterr()
    assert sorted(p.name for p in run_dir.rglob("*")) == before
