"""The training runner (issue 4): run directory, resume bit-identity, Ctrl-C, NaN stop, eval,
validation before writing.

Compilation dominates, so every training here uses one tiny configuration (route/N3_M3 with a
15-step horizon, 2 runs, 48 episodes in chunks of 16), the runner's in-process program cache, and
a persistent XLA cache shared by the test processes.
"""

from __future__ import annotations

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bicl.errors import BiclError
from bicl.experiments import runner
from bicl.experiments.report import params_sha256
from bicl.experiments.rundir import read_metrics_jsonl
from bicl.solvers.alignment import penalty_schedule

ENV = "route/N3_M3"
OVERRIDES = {"max_steps": 15}
CONFIG = {
    "n_envs": 8,
    "eval_every": 16,
    "eval_episodes": 4,
    "batch_size": 16,
    "buffer_size": 256,
    "warmup": 32,
}
# the reference teams cost a compile of their own: only the `full` run computes them
KW = dict(
    c=10.0, seeds=2, seed=0, overrides=OVERRIDES, config={**CONFIG, "reference": False},
    progress=False,
)  # fmt: skip


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """An uninterrupted 48-episode run."""
    out = tmp_path_factory.mktemp("full") / "run"
    return runner.train(ENV, out=out, episodes=48, **{**KW, "config": CONFIG})


def _rows_without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# ---------------------------------------------------------------------------------------------
# resume


def test_resume_bit_identical(full, tmp_path):
    out = tmp_path / "run"
    first = runner.train(ENV, out=out, episodes=16, **KW)
    assert first.summary["episodes"] == 16
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["episode"] == 16
    resumed = runner.resume(out, episodes=48, progress=False)
    assert resumed.params_sha256 == full.params_sha256
    assert resumed.summary["episodes"] == 48
    # the metrics files are rewritten from the checkpoint's history: same rows as uninterrupted
    assert _rows_without_wall(read_metrics_jsonl(out / "metrics.jsonl")) == _rows_without_wall(
        read_metrics_jsonl(full.out / "metrics.jsonl")
    )
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["episodes"] == 48
    assert cfg["resumed"][0]["from_episode"] == 16


#: the real baselines (tests/test_reproduce.py resumes Bi-CL stand-ins), each on the cheapest
#: task it takes (MADDPG needs continuous moves), with small networks and one 4-episode
#: iteration per evaluation interval
BASELINES = {
    "maddpg": ("route/N3_M3", {"max_steps": 15}, {"ddpg.hidden": [16, 16]}),
    "qmix": ("graph/dense_3_5/0", {}, {"qmix.hidden": [16, 16], "qmix.mixer_embed": 8}),
    "mappo": ("graph/dense_3_5/0", {}, {"ppo.hidden": [16, 16]}),
}
BASELINE_CONFIG = {
    "n_envs": 4, "eval_every": 4, "eval_episodes": 2, "batch_size": 16, "buffer_size": 256,
    "warmup": 16, "updates_per_step": 1, "checkpoint_every": 1, "reference": False,
}  # fmt: skip


def test_weighted_qmix_upper_level_resumes_bit_identically(tmp_path):
    """Bi-CL's graph upper level with Weighted QMIX keeps a central Q* beside its agents and
    mixer, and Q* gives the later TD targets: a resumed run whose Q* were lost or stale would
    part from the uninterrupted one. E episodes then resumed to 2E end as 2E straight, bit for
    bit (parameters and every metric row, Q*'s own loss included)."""
    config = {
        **BASELINE_CONFIG, "qmix.hidden": [16, 16], "qmix.mixer_embed": 8,
        "qmix.central_hidden": [16, 16], "qmix.weighting": "central",
    }  # fmt: skip
    kw = dict(c=10.0, seeds=1, seed=0, config=config, progress=False)
    out = tmp_path / "resumed"
    first = runner.train("graph/dense_3_5/0", out=out, episodes=4, **kw)
    resumed = runner.resume(out, episodes=8, progress=False)
    full = runner.train("graph/dense_3_5/0", out=tmp_path / "full", episodes=8, **kw)
    assert first.params_sha256 != full.params_sha256
    assert resumed.params_sha256 == full.params_sha256
    rows = read_metrics_jsonl(out / "metrics.jsonl")
    assert [r["episode"] for r in rows] == [0, 4, 8]
    assert all(r["central_loss"] > 0 for r in rows[1:])
    assert _rows_without_wall(rows) == _rows_without_wall(
        read_metrics_jsonl(full.out / "metrics.jsonl")
    )


@pytest.mark.parametrize("algo", sorted(BASELINES))
def test_baseline_resume_bit_identical(algo, tmp_path):
    """E episodes, then resumed to 2E, end as 2E uninterrupted ones: same parameters (hash) and
    the same metric rows, bit for bit."""
    env, overrides, algo_config = BASELINES[algo]
    kw = dict(
        seeds=1, seed=0, overrides=overrides, config={**BASELINE_CONFIG, **algo_config},
        progress=False,
    )  # fmt: skip
    out = tmp_path / "resumed"
    first = runner.train(env, algo, out=out, episodes=4, **kw)
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["episode"] == 4
    resumed = runner.resume(out, episodes=8, progress=False)
    # the resumed program compiled for 8 episodes serves the uninterrupted run (in-process cache)
    full = runner.train(env, algo, out=tmp_path / "full", episodes=8, **kw)
    assert resumed.summary["algo"] == full.summary["algo"] == algo
    assert resumed.summary["episodes"] == full.summary["episodes"] == 8
    assert first.params_sha256 != full.params_sha256  # the second interval did learn
    assert resumed.params_sha256 == full.params_sha256
    rows = read_metrics_jsonl(out / "metrics.jsonl")
    assert [r["episode"] for r in rows] == [0, 4, 8]
    assert _rows_without_wall(rows) == _rows_without_wall(
        read_metrics_jsonl(full.out / "metrics.jsonl")
    )
    # a baseline's runs are its seeds: no c in the run list, the summary or the metrics
    cfg = json.loads((full.out / "config.json").read_text())
    assert "c" not in cfg and cfg["runs"] == [
        {"run": 0, "seed_index": 0, "hparams": {"penalty_rate": 2e-3, "h": 3000.0}}
    ]
    assert "c" not in full.summary and "per_c" not in full.summary
    assert [set(r) & {"run", "seed_index", "c"} for r in full.summary["runs"]] == [
        {"run", "seed_index"}
    ]
    assert all("c" not in r for r in rows)
    assert "c" not in (full.out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert [p.name for p in (full.out / "tb").iterdir()] == ["run00_seed0"]
    assert "| seeds | T-Reward |" in (full.out / "report.md").read_text()
    # the dummy c = 0 of older callers (bicl reproduce) still reads as no c: the same training
    legacy = runner.train(env, algo, out=tmp_path / "legacy", episodes=8, c=[0.0], **kw)
    assert legacy.params_sha256 == full.params_sha256
    assert legacy.summary["runs"] == full.summary["runs"]


def test_run_identity_per_algorithm():
    """Bi-CL runs are (c, seed) pairs, c-major, the same seed keys for every c; a baseline's
    runs are its seeds and it refuses a c (except the dummy 0 of older callers)."""
    bicl_plan = runner.resolve(ENV, seeds=2, episodes=16, config=KW["config"], c=[0.0, 5.0])
    assert bicl_plan.run_info == [
        {"run": 0, "seed_index": 0, "c": 0.0},
        {"run": 1, "seed_index": 1, "c": 0.0},
        {"run": 2, "seed_index": 0, "c": 5.0},
        {"run": 3, "seed_index": 1, "c": 5.0},
    ]
    keys = np.asarray(bicl_plan.keys())
    assert keys.shape == (4, 2) and (keys[:2] == keys[2:]).all()
    assert runner.resolve(ENV, episodes=16, config=KW["config"]).c_values == runner.DEFAULT_C
    for c in (None, 0.0, [0.0]):
        plan = runner.resolve(ENV, "maddpg", c=c, seeds=2, episodes=16, config=KW["config"])
        assert plan.c_values == ()
        assert plan.run_info == [{"run": 0, "seed_index": 0}, {"run": 1, "seed_index": 1}]
        assert np.asarray(plan.keys()).shape == (2, 2)
    for c in (5.0, [0.0, 1.0]):
        with pytest.raises(BiclError, match="maddpg takes no c") as info:
            runner.resolve(ENV, "maddpg", c=c, episodes=16, config=KW["config"])
        assert "\n" not in str(info.value)


def test_resume_of_finished_run_rewrites_outputs_only(full, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(full.out, out)
    (out / "summary.json").unlink()
    again = runner.resume(out, progress=False)
    assert again.params_sha256 == full.params_sha256
    assert (out / "summary.json").exists()


def test_resume_refuses_fewer_episodes_and_non_run_dirs(full, tmp_path):
    with pytest.raises(BiclError, match="below the 48 episodes"):
        runner.resume(full.out, episodes=32, progress=False)
    with pytest.raises(BiclError, match="does not exist"):
        runner.resume(tmp_path / "nothing", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BiclError, match="config"):
        runner.resume(tmp_path / "empty", progress=False)
    with pytest.raises(BiclError, match="multiple of eval_every"):
        runner.resume(full.out, episodes=50, progress=False)


# ---------------------------------------------------------------------------------------------
# Ctrl-C and divergence (the compiled chunk is wrapped so the event happens at a known chunk)


def _patched_chunk(monkeypatch, on_call: int, effect):
    real = runner.programs
    calls = {"n": 0}

    def programs(plan):
        progs = real(plan)

        def chunk(runs, hps):
            calls["n"] += 1
            new, metrics = progs.chunk(runs, hps)
            if calls["n"] == on_call:
                return effect(new, metrics)
            return new, metrics

        return runner.Programs(progs.init, progs.first, chunk, progs.trajectory)

    monkeypatch.setattr(runner, "programs", programs)


def test_ctrl_c_saves_checkpoint_and_resume_is_bit_identical(full, tmp_path, monkeypatch):
    def interrupt(new, metrics):
        raise KeyboardInterrupt

    _patched_chunk(monkeypatch, on_call=2, effect=interrupt)  # during episodes 16..32
    out = tmp_path / "run"
    with pytest.raises(runner.TrainingInterrupted) as info:
        runner.train(ENV, out=out, episodes=48, **KW)
    message = str(info.value)
    assert "episode 16 of 48" in message and f"bicl train --resume {out}" in message
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["episode"] == 16
    episodes = sorted({r["episode"] for r in read_metrics_jsonl(out / "metrics.jsonl")})
    assert episodes == [0, 16]
    assert not (out / "summary.json").exists()
    monkeypatch.undo()
    resumed = runner.resume(out, progress=False)
    assert resumed.params_sha256 == full.params_sha256


def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    def poison(new, metrics):
        bad = dict(metrics)
        bad["critic_loss"] = metrics["critic_loss"].at[1].set(np.nan)
        return new, bad

    _patched_chunk(monkeypatch, on_call=2, effect=poison)
    out = tmp_path / "run"
    with pytest.raises(runner.TrainingDiverged) as info:
        runner.train(ENV, out=out, episodes=48, **KW)
    message = str(info.value)
    assert "\n" not in message
    assert "critic_loss" in message and "episode 32" in message
    assert "run 1 (seed index 1, c=10)" in message and "episode 16" in message
    assert isinstance(info.value, BiclError)
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["episode"] == 16
    rows = read_metrics_jsonl(out / "metrics.jsonl")
    assert max(r["episode"] for r in rows) == 16
    assert all(r["critic_loss"] is None or np.isfinite(r["critic_loss"]) for r in rows)


# ---------------------------------------------------------------------------------------------
# the run directory


def test_run_directory_contents(full):
    out = full.out
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"]["name"] == ENV and cfg["env"]["overrides"] == OVERRIDES
    assert cfg["env"]["params"]["max_steps"] == 15 and cfg["env"]["params"]["n_robots"] == 3
    assert cfg["algo"]["name"] == "bicl"
    assert {"ddpg", "qmix", "imitation"} <= set(cfg["algo"]["config"])
    assert cfg["train"]["eval_every"] == 16 and cfg["train"]["episodes"] == 48
    hp = {"c": 10.0, "penalty_rate": 2e-3, "h": 3000.0}
    assert [r["hparams"] for r in cfg["runs"]] == [hp, hp]
    assert cfg["seeds"] == 2 and cfg["versions"]["jax"] == jax.__version__

    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 2  # evaluation points 0, 16, 32, 48 x 2 runs
    assert [int(r["episode"]) for r in rows] == [0, 0, 16, 16, 32, 32, 48, 48]
    for col in (
        "run",
        "seed_index",
        "c",
        "rl_reward",
        "t_reward",
        "r_gap",
        "c_k",
        "critic_loss",
        "actor_loss",
        "imitation_loss",
        "train_return",
        "wall_s",
    ):
        assert col in rows[0], col
    assert rows[0]["critic_loss"] == ""  # no update before episode 0
    jsonl = read_metrics_jsonl(out / "metrics.jsonl")
    assert len(jsonl) == len(rows)
    assert [float(r["t_reward"]) for r in rows] == [r["t_reward"] for r in jsonl]
    for r in jsonl:
        assert r["r_gap"] == pytest.approx(r["rl_reward"] - r["t_reward"], abs=1e-5)

    events = list((out / "tb").rglob("events.out.tfevents.*"))
    assert len({e.parent.name for e in events}) == 2

    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "t_reward_mean",
        "t_reward_ci95",
        "rl_reward_mean",
        "r_gap_mean",
        "convergence_episode",
        "episodes",
        "wall_s",
        "params_sha256",
    ):
        assert key in summary, key
    finals = [r["t_reward"] for r in jsonl if r["episode"] == 48]
    assert summary["t_reward_mean"] == pytest.approx(np.mean(finals))
    lo, hi = summary["t_reward_ci95"]
    assert min(finals) - 1e-6 <= lo <= hi <= max(finals) + 1e-6
    assert summary["episodes"] == 48 and len(summary["runs"]) == 2
    assert summary["convergence_episode"] is None  # 4 points < the 10-point window

    # the hash is of the final parameters, and the final checkpoint holds exactly them
    plan, runs, history, _ = runner.load_run(out)
    assert (
        params_sha256(jax.device_get(plan.algo.parameters(runs.algo))) == summary["params_sha256"]
    )
    assert history[-1]["episode"] == 48

    for rel in summary["plots"].values():
        assert (out / rel).read_bytes()[:4] == b"\x89PNG"
    assert set(summary["plots"].values()) == {"plots/curves.png", "plots/execution.png"}
    report = (out / "report.md").read_text()
    t_mean, (lo, hi) = summary["t_reward_mean"], summary["t_reward_ci95"]
    assert f"| 10 | 2 | {t_mean:.2f} | [{lo:.2f}, {hi:.2f}] |" in report
    assert "plots/curves.png" in report
    ref = summary["reference"]
    assert ref["episodes"] == CONFIG["eval_episodes"] and ref["naive"] > ref["random"]
    assert (
        "naive team (the task's naive moves, best variant, greedy guards) "
        f"**{ref['naive']:.2f}**" in report
    )
    # the optimum (not in the shipped table for max_steps=15: computed, it is small)
    import bicl
    from bicl.analysis.optimum import exact_optimum

    opt = exact_optimum(bicl.make(ENV, **OVERRIDES)).team_return
    assert ref["optimum"] == pytest.approx(opt) and summary["optimum"] == ref["optimum"]
    assert summary["optimality_gap"] == pytest.approx((opt - t_mean) / abs(opt))
    for r in summary["runs"]:
        assert r["optimality_gap"] == pytest.approx((opt - r["t_reward"]) / abs(opt))
    assert f"{100 * summary['optimality_gap']:.1f}%" in report
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]  # atomic writes left no temp


def test_c_grid_runs_in_one_program(tmp_path):
    out = tmp_path / "grid"
    # a steep schedule (midpoint at episode 12): c_k changes between the iterations of a chunk
    config = {**KW["config"], "h": 12.0, "penalty_rate": 0.2}
    kw = {**KW, "c": [0.0, 5.0], "seeds": 1, "config": config}
    res = runner.train(ENV, out=out, episodes=16, **kw)
    assert [r["c"] for r in res.summary["runs"]] == [0.0, 5.0]
    assert [e["c"] for e in res.summary["per_c"]] == [0.0, 5.0]
    cfg = json.loads((out / "config.json").read_text())
    assert [r["hparams"] for r in cfg["runs"]] == [
        {"c": c, "penalty_rate": 0.2, "h": 12.0} for c in (0.0, 5.0)
    ]
    rows = read_metrics_jsonl(out / "metrics.jsonl")
    assert {r["episode"] for r in rows} == {0, 16}
    n_envs, every = cfg["train"]["n_envs"], cfg["train"]["eval_every"]
    assert res.plan.iterations == every // n_envs == 2
    for r in rows:
        if r["episode"] == 0:
            assert r["c_k"] is None  # no training iteration yet
            continue
        hp = cfg["runs"][r["run"]]["hparams"]
        # each iteration takes c_k at the episode count it starts from (0, 8); a row holds the
        # mean over the chunk's iterations
        starts = np.arange(r["episode"] - every, r["episode"], n_envs)
        want = np.mean(np.asarray(penalty_schedule(starts, hp["c"], hp["penalty_rate"], hp["h"])))
        assert r["c_k"] == pytest.approx(float(want), rel=1e-6), r
    c_k = {r["c"]: r["c_k"] for r in rows if r["episode"] == 16}
    assert c_k[0.0] == 0.0 and c_k[5.0] > 0.0  # c = 0 disables the penalty
    assert "| 0 | 1 |" in (out / "report.md").read_text()


def test_eval_run_dir_writes_nothing(full):
    before = sorted((p.relative_to(full.out), p.stat().st_mtime_ns) for p in full.out.rglob("*"))
    res = runner.evaluate_run_dir(full.out, episodes=5)
    after = sorted((p.relative_to(full.out), p.stat().st_mtime_ns) for p in full.out.rglob("*"))
    assert before == after
    assert res["episode"] == 48 and len(res["runs"]) == 2
    assert res["t_reward_mean"] == pytest.approx(np.mean([r["t_reward"] for r in res["runs"]]))


def test_run_written_before_eval_actor_keeps_the_online_actor(full):
    """A config.json written before ``ddpg.eval_actor`` existed ran its greedy policy on the
    online actor: read back without the key it gets ``online``, not the current default;
    with the key it keeps what it says."""
    from bicl.experiments.config import plan_from_config

    cfg = json.loads((full.out / "config.json").read_text())
    ddpg = cfg["algo"]["config"]["ddpg"]
    assert ddpg["eval_actor"] == "average" and ddpg["policy_delay"] == 1  # Bi-CL's defaults
    assert plan_from_config(cfg).algo.cfg.ddpg.eval_actor == "average"
    ddpg["eval_actor"] = "target"
    assert plan_from_config(cfg).algo.cfg.ddpg.eval_actor == "target"
    del cfg["algo"]["config"]["ddpg"]["eval_actor"]
    assert plan_from_config(cfg).algo.cfg.ddpg.eval_actor == "online"


def test_run_written_before_the_hold_late_and_stop_defaults_keeps_them_off(full):
    """Bi-CL's defaults hold a stuck team's exploration, add late updates, stop exactly inside
    an opening band and reach the top speed before tanh saturates; a config.json without
    those keys ran with them off, and reads back so, whatever the defaults say."""
    from bicl.experiments.config import plan_from_config
    from bicl.learners.ddpg import DDPGConfig

    keys = ("hold_prob", "hold_team", "hold_steps", "hold_when_stuck",
            "late_updates_per_step", "late_from_episode",
            "stop_band", "stop_band_episodes", "velocity_margin")  # fmt: skip
    cfg = json.loads((full.out / "config.json").read_text())
    ddpg = cfg["algo"]["config"]["ddpg"]
    assert ddpg["hold_when_stuck"] is True and ddpg["late_updates_per_step"] == 40
    assert (ddpg["stop_band"], ddpg["stop_band_episodes"]) == (0.2, 1500)
    assert (ddpg["velocity_margin"], ddpg["noise_decay_episodes"]) == (0.1, 1500)
    for k in keys:
        del ddpg[k]
    old = plan_from_config(cfg).algo.cfg.ddpg
    plain = DDPGConfig()
    assert {k: getattr(old, k) for k in keys} == {k: getattr(plain, k) for k in keys}
    assert old.hold_prob == 0.0 and old.late_updates_per_step == 0
    assert old.stop_band == 0.0 and old.velocity_margin == 0.0
    # a key every config.json has keeps the file's value, not the default's
    assert old.noise_decay_episodes == 1500


def test_run_written_before_the_falling_graph_learning_rate_keeps_it_constant(full):
    """Bi-CL's upper-level QMIX learning rate falls to a tenth by default; a config.json
    without ``qmix.lr_end`` ran at a constant rate and reads back so."""
    from bicl.experiments.config import plan_from_config

    cfg = json.loads((full.out / "config.json").read_text())
    qmix = cfg["algo"]["config"]["qmix"]
    assert qmix["lr_end"] == 0.1 and qmix["lr_decay_episodes"] == 10000
    assert plan_from_config(cfg).algo.cfg.qmix.lr_end == 0.1
    qmix["lr_end"] = 0.5
    assert plan_from_config(cfg).algo.cfg.qmix.lr_end == 0.5
    del qmix["lr_end"]
    assert plan_from_config(cfg).algo.cfg.qmix.lr_end == 1.0


def test_progress_log_lines_when_not_a_terminal(full, tmp_path, capsys):
    runner.train(ENV, out=tmp_path / "log", episodes=16, **{**KW, "progress": True})
    err = capsys.readouterr().err
    assert "[bicl] episode 0/16" in err and "[bicl] episode 16/16" in err


def test_progress_modes_and_eta(capsys):
    """The one progress class of bicl train and bicl reproduce: off prints nothing; without a
    terminal, log lines stand in for the bar; the ETA is measured from the second update on
    (the first interval includes compilation)."""
    from bicl.experiments import progress

    off = progress.Progress(False, 10, label="x", unit="episodes")
    off.update(5, "s")
    off.log("hidden")
    off.message("hidden")
    off.close()
    assert off.mode == "off" and capsys.readouterr().err == ""

    clock = iter([0.0, 100.0, 102.0])
    bar = progress.Progress(True, 10, label="x", unit="episodes", clock=lambda: next(clock))
    assert bar.mode == "log"  # pytest's stderr is not a terminal
    bar.update(0)  # compilation: 100 s
    assert bar.eta_s() is None
    bar.update(2)
    bar.update(4)  # 2 s per 2 episodes since the second update: 6 episodes left
    assert bar.eta_s() == pytest.approx(6.0)
    bar.log("a log line")
    bar.message("a message")
    bar.close()
    assert capsys.readouterr().err.splitlines() == ["a log line", "a message"]


# ---------------------------------------------------------------------------------------------
# validation happens before anything is written


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(env="route/nope"), "unknown route preset"),
        (dict(env="maze/1"), "unknown environment"),
        (dict(algo="ppo"), "unknown algorithm"),
        (dict(c=-1.0), "c must be >= 0"),
        (dict(c=[1.0, 1.0]), "repeat"),
        (dict(seeds=0), "seeds must be >= 1"),
        (dict(episodes=0), "episodes must be >= 1"),
        (dict(episodes=40), "multiple of eval_every"),
        (dict(overrides={"n_robots": 0}), "n_robots"),
        (dict(overrides={"v_max": 0}), "v_max"),
        (dict(overrides={"beta": 1.5}), "beta"),
        (dict(overrides={"wings": 2}), "unknown route parameter"),
        (dict(config={"eval_every": 12}), "multiple of n_envs"),
        (dict(config={"n_envs": 0}), "n_envs must be >= 1"),
        (dict(config={"gamma": 1.5}), "gamma"),
        (dict(config={"warmup": 10_000}), "warmup"),
        (dict(config={"ddpg.actor_lr": "fast"}), "finite number"),
        (dict(config={"ddpg.wings": 1}), "unknown --config key"),
        (dict(config={"episodes": 5}), "own argument"),
        (dict(config={"imitation.loss": "hinge"}), "invalid bicl configuration"),
        (dict(config={"reference": "yes"}), "true or false"),
        (dict(config={"checkpoint_every": 0}), "checkpoint_every must be >= 1"),
        (dict(algo="maddpg"), "maddpg takes no c"),  # KW's c = 10
    ],
)
def test_bad_input_writes_nothing(tmp_path, kwargs, message):
    out = tmp_path / "run"
    args = {**KW, "episodes": 48, **kwargs}
    if "config" in kwargs:
        args["config"] = {**KW["config"], **kwargs["config"]}
    env = args.pop("env", ENV)
    with pytest.raises(BiclError, match=message) as info:
        runner.train(env, out=out, **args)
    assert "\n" not in str(info.value)
    assert not out.exists()


def test_non_empty_out_needs_force(full, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "summary.json").write_text("{}")  # a stale entry of an older run
    with pytest.raises(BiclError, match="not empty"):
        runner.train(ENV, out=out, episodes=16, **KW)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "summary.json"]
    res = runner.train(ENV, out=out, episodes=16, force=True, **KW)
    assert (out / "notes.txt").read_text() == "mine"  # --force removes only run entries
    assert json.loads((out / "summary.json").read_text())["episodes"] == 16
    assert res.summary["episodes"] == 16


# ---------------------------------------------------------------------------------------------
# plots of executions (a random team: no training needed)


def _random_rollout(env):
    from bicl.rl.evaluation import rollout

    def act(state, key):
        k_x, k_y = jax.random.split(key)
        space = env.move_space
        if hasattr(space, "low"):
            x = jax.random.uniform(k_x, (env.n_robots,), minval=0.0, maxval=space.high)
        else:
            x = jax.random.categorical(k_x, jnp.where(env.move_mask(state), 0.0, -1e9))
        y = jax.random.categorical(k_y, jnp.where(env.guard_mask(state, x), 0.0, -1e9))
        return x, y

    return jax.device_get(jax.jit(lambda k: rollout(env, act, k))(jax.random.PRNGKey(3)))


def test_execution_plots(tmp_path):
    import bicl
    from bicl.experiments.plots import plot_training_curves
    from bicl.tasks.graph.draw import plot_graph_execution
    from bicl.tasks.route.draw import plot_route_trajectory

    route = bicl.make(ENV, max_steps=20)
    png = plot_route_trajectory(route, _random_rollout(route), tmp_path / "route.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
    graph = bicl.make("graph/sparse_3_5/0")
    png = plot_graph_execution(graph, _random_rollout(graph), tmp_path / "graph.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
    ep = np.arange(0, 100, 10)
    curves = np.cumsum(np.ones((10, 4)), axis=0)
    png = plot_training_curves(ep, curves, curves - 1, [0, 0, 5, 5], tmp_path / "curves.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
