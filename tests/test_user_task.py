"""A user's own task, given as ``FILE.py:FACTORY``, trains, evaluates and reports end to end
through ``bicl train`` and ``runner.train`` without the optional capabilities (naive team,
exact optimum, execution plot); and a run directory of another format is refused on resume."""

from __future__ import annotations

import json
import pathlib

import pytest

from bicl.cli import main
from bicl.errors import UnknownEnvError
from bicl.experiments import runner
from bicl.experiments.rundir import RUN_FORMAT
from bicl.tasks.registry import make

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"
SPEC = f"{EXAMPLE}:make_corridor"
CONFIG = dict(n_envs=4, eval_every=16, eval_episodes=3, warmup=32, batch_size=16, buffer_size=256)
CONFIG_ARGS = [a for k, v in CONFIG.items() for a in ("--config", f"{k}={v}")]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bicl: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("user") / "corridor"
    argv = ["train", "--env", SPEC, "--c", "1", "--seeds", "2", "--episodes", "32"]
    code = main([*argv, "--set", "n=2", *CONFIG_ARGS, "--out", str(out), "--no-progress"])
    assert code == 0
    return out


def test_cli_trains_a_user_task_and_reports_what_is_absent(cli_run):
    summary = json.loads((cli_run / "summary.json").read_text())
    assert summary["episodes"] == 32 and len(summary["runs"]) == 2
    assert summary["env"] == SPEC  # absolute path: --resume works from any directory
    ref = summary["reference"]
    assert ref["naive"] is None and ref["optimum"] is None and ref["random"] < 0
    assert summary["optimality_gap"] is None
    assert summary["absent"] == [
        "naive team (n_naive_options)",
        "exact optimum (exact_space)",
        "execution plot (plot_execution)",
    ]
    assert set(summary["plots"].values()) == {"plots/curves.png"}
    report = (cli_run / "report.md").read_text()
    assert "naive team: not defined by this task" in report
    assert "Not defined by this task: naive team" in report
    assert f"{summary['t_reward_mean']:.2f}" in report
    config = json.loads((cli_run / "config.json").read_text())
    assert config["env"]["overrides"] == {"n": 2} and config["env"]["params"]["n"] == 2


def test_eval_and_runner_train_on_the_same_task(cli_run, tmp_path, capsys):
    assert main(["eval", str(cli_run), "--episodes", "2", "--json", "--trust-code"]) == 0
    assert json.loads(capsys.readouterr().out)["episode"] == 32
    res = runner.train(
        SPEC, out=tmp_path / "api", c=1.0, seeds=2, episodes=32, overrides={"n": 2},
        config=CONFIG, progress=False,
    )  # fmt: skip
    cli = json.loads((cli_run / "summary.json").read_text())
    # same arguments, same numbers: the file task is as reproducible as a built-in one
    assert res.summary["params_sha256"] == cli["params_sha256"]
    assert (tmp_path / "api" / "report.md").is_file()


def test_resume_refuses_another_run_directory_format(cli_run, tmp_path, capsys):
    old = tmp_path / "old"
    old.mkdir()
    for p in cli_run.rglob("*"):
        dst = old / p.relative_to(cli_run)
        if p.is_dir():
            dst.mkdir(exist_ok=True)
        else:
            dst.write_bytes(p.read_bytes())
    config = json.loads((old / "config.json").read_text())
    config["format"] = 1
    (old / "config.json").write_text(json.dumps(config))
    before = sorted((p, p.stat().st_mtime_ns) for p in old.rglob("*"))
    assert main(["train", "--resume", str(old), "--episodes", "48", "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert f"format 1 and this bicl reads format {RUN_FORMAT}" in line
    assert sorted((p, p.stat().st_mtime_ns) for p in old.rglob("*")) == before


@pytest.mark.parametrize(
    "name, message",
    [
        ("no/such/file.py:make", "does not exist"),
        (f"{EXAMPLE}:nothing_here", "defines no callable 'nothing_here'"),
        ("builtins:dict", "returned dict, not a bicl.Environment"),
        (f"{EXAMPLE}:", "FILE.py:FACTORY"),
        ("no_such_module_xyz:make", "cannot import task module"),
    ],
)
def test_bad_user_task_names(name, message):
    with pytest.raises((UnknownEnvError, ValueError), match=message):
        make(name)


def test_bad_user_task_on_the_cli_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x"
    argv = ["train", "--env", f"{EXAMPLE}:make_corridor", "--set", "colour=1", "--out", str(out)]
    assert main(argv) == 2
    assert "unexpected keyword argument 'colour'" in _one_error_line(capsys)
    assert not out.exists()
