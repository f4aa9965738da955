"""``bicl train`` / ``bicl eval`` (issue 4): bad input exits 2 with one line and writes nothing;
a tiny end-to-end train -> eval -> resume; exit codes of divergence (3) and Ctrl-C (130)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from test_runner import BASELINE_CONFIG, BASELINES, CONFIG, ENV, _patched_chunk

from bicl.cli import main
from bicl.experiments import runner

TINY = [
    "--set", "max_steps=15",
    *[arg for k, v in CONFIG.items() for arg in ("--config", f"{k}={v}")],
    "--config", "reference=false",
    "--no-progress",
]  # fmt: skip


def _train(out, *extra):
    return ["train", "--env", ENV, "--seeds", "2", "--episodes", "32", "--out", str(out), *extra]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bicl: error: ")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "route/N9_M9"], "unknown route preset"),
        (["--algo", "dqn"], "unknown algorithm"),
        (["--c", "-1"], "c must be >= 0"),
        (["--c", "10", "-5"], "c must be >= 0"),
        (["--set", "n_robots=0"], "n_robots must be >= 1"),
        (["--set", "v_max=0"], "v_max must be > 0"),
        (["--set", "v_max=-2"], "v_max must be > 0"),
        (["--set", "beta=1"], "beta must be in (0, 1)"),
        (["--set", "beta=0"], "beta must be in (0, 1)"),
        (["--episodes", "0"], "episodes must be >= 1"),
        (["--episodes", "-16"], "episodes must be >= 1"),
        (["--set", "v_max"], "--set expects key=value"),
        (["--set", "=3"], "--set key must be a parameter name"),
        (["--config", "n_envs"], "--config expects key=value"),
        (["--config", "warp=9"], "unknown --config key"),
        (["--config", "ddpg.stop_band=1.5"], "stop band must be in [0, 1)"),
        (["--seeds", "0"], "seeds must be >= 1"),
        # a baseline has no c, not even the c = 0 the API still reads as none
        (["--algo", "maddpg", "--c", "5"], "maddpg takes no c (--c)"),
        (["--algo", "qmix", "--c", "0"], "qmix takes no c (--c)"),
    ],
)
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    # later flags win in argparse, so the bad value overrides the tiny defaults
    assert main(_train(out, *TINY, *argv)) == 2
    assert message in _one_error_line(capsys)
    assert not out.exists()


def test_existing_non_empty_out_is_left_alone(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    before = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    assert main(_train(out, *TINY)) == 2
    assert "not empty; pass --force" in _one_error_line(capsys)
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == before


def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as stop:  # argparse's own errors (e.g. a non-integer --episodes)
        return stop.code


def test_malformed_numbers_and_missing_flags(tmp_path, capsys):
    for argv, message in [
        (["train", "--env", ENV, "--episodes", "ten", "--out", str(tmp_path / "a")], "invalid int"),
        (["train", "--env", ENV, "--c", "x", "--out", str(tmp_path / "a")], "invalid float"),
        (["train", "--env", ENV], "--out is required"),
        (["train", "--out", str(tmp_path / "a")], "--env is required"),
        (["train", "--resume", str(tmp_path / "none")], "does not exist"),
        (["train", "--resume", str(tmp_path), "--env", ENV], "not allowed with it"),
        (["eval", str(tmp_path)], "config"),
        (["eval", str(tmp_path), "--episodes", "0"], "episodes must be >= 1"),
    ]:
        assert _exit_code(argv) == 2, argv
        assert message in _one_error_line(capsys), argv
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "bicl.cli", "train", "--env", "route/N3_M3", "--set", "beta=2",
         "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bicl: error: beta must be in (0, 1)")
    assert not out.exists()


def test_train_eval_resume_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train(out, "--c", "10", *TINY)) == 0
    shown = capsys.readouterr().out
    assert "T-Reward" in shown and f"report:  {out / 'report.md'}" in shown
    assert "execution.png" in shown
    assert json.loads((out / "summary.json").read_text())["episodes"] == 32

    assert main(["eval", str(out), "--episodes", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["episode"] == 32 and len(res["runs"]) == 2
    assert res["t_reward_mean"] == pytest.approx(np.mean([r["t_reward"] for r in res["runs"]]))
    assert main(["eval", str(out), "--episodes", "3"]) == 0
    assert "mean" in capsys.readouterr().out

    assert main(["train", "--resume", str(out), "--episodes", "48", "--no-progress"]) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 48
    # the CLI maps its flags exactly like the API: same arguments, same parameters
    api = runner.train(
        ENV, out=tmp_path / "api", c=10.0, seeds=2, episodes=48, overrides={"max_steps": 15},
        config={**CONFIG, "reference": False}, progress=False,
    )  # fmt: skip
    assert summary["params_sha256"] == api.params_sha256


def test_divergence_exits_3_and_ctrl_c_exits_130(tmp_path, capsys, monkeypatch):
    def poison(new, metrics):
        return new, {**metrics, "actor_loss": metrics["actor_loss"] * np.inf}

    _patched_chunk(monkeypatch, on_call=1, effect=poison)
    assert main(_train(tmp_path / "nan", *TINY)) == 3
    line = _one_error_line(capsys)
    assert "actor_loss" in line and "episode 16" in line
    monkeypatch.undo()

    def interrupt(new, metrics):
        raise KeyboardInterrupt

    _patched_chunk(monkeypatch, on_call=1, effect=interrupt)
    out = tmp_path / "stop"
    assert main(_train(out, *TINY)) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"bicl: interrupted at episode 0 of 32; checkpoint saved in {out}/checkpoints; "
        f"continue with: bicl train --resume {out}"
    ]
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["episode"] == 0


def test_baseline_trains_and_evaluates_without_c(tmp_path, capsys):
    """``bicl train --algo maddpg`` needs no --c; its summary, table and eval have no c."""
    env, overrides, algo_config = BASELINES["maddpg"]
    settings = [
        a for k, v in {**BASELINE_CONFIG, **algo_config}.items()
        for a in ("--config", f"{k}={json.dumps(v)}")
    ]  # fmt: skip
    out = tmp_path / "run"
    argv = ["train", "--env", env, "--algo", "maddpg", "--seeds", "1", "--episodes", "4"]
    sets = [a for k, v in overrides.items() for a in ("--set", f"{k}={v}")]
    assert main([*argv, *sets, *settings, "--out", str(out), "--no-progress"]) == 0
    header = next(line for line in capsys.readouterr().out.splitlines() if "seeds" in line)
    assert "T-Reward" in header and not re.search(r"\bc\b", header)
    summary = json.loads((out / "summary.json").read_text())
    assert "c" not in summary and "per_c" not in summary
    assert [(r["run"], r["seed_index"], "c" in r) for r in summary["runs"]] == [(0, 0, False)]
    assert main(["eval", str(out), "--episodes", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert "per_c" not in res and all("c" not in r for r in res["runs"])
    assert res["t_reward_ci95"][0] <= res["t_reward_mean"] <= res["t_reward_ci95"][1]
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    shown = capsys.readouterr().out.splitlines()
    header = next(line for line in shown if "seed index" in line)
    assert not re.search(r"\bc\b", header) and any("mean" in line for line in shown)
