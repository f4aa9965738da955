"""A run directory is data, not code: one whose ``config.json`` names a user task
(``module:FACTORY`` or ``FILE.py:FACTORY``) is refused by ``eval``, ``--resume`` and ``compare``
with one line and exit 2, running nothing it names, unless the user passes ``--trust-code``."""

from __future__ import annotations

import json
import pathlib
import shutil

import pytest

from bicl.cli import main
from bicl.experiments import runner
from bicl.experiments.config import UntrustedCode

CORRIDOR = pathlib.Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"
CONFIG = {
    "n_envs": 4, "eval_every": 4, "eval_episodes": 2, "batch_size": 8, "buffer_size": 64,
    "warmup": 8, "reference": False,
}  # fmt: skip


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("user") / "run"
    runner.train(f"{CORRIDOR}:make_corridor", out=out, episodes=4, seeds=1, c=1.0,
                 config=CONFIG, progress=False)  # fmt: skip
    return out


@pytest.fixture
def hostile(user_run, tmp_path):
    """A copy of a real run directory whose config.json names ``os:system`` with a command
    that would leave a marker file."""
    out = tmp_path / "hostile"
    shutil.copytree(user_run, out)
    marker = tmp_path / "ran"
    cfg = json.loads((out / "config.json").read_text())
    cfg["env"]["name"] = "os:system"
    cfg["env"]["overrides"] = {"command": f"touch {marker}"}
    (out / "config.json").write_text(json.dumps(cfg))
    return out, marker


@pytest.mark.parametrize("argv", [
    ["eval", "{d}"],
    ["train", "--resume", "{d}", "--episodes", "8", "--no-progress"],
    ["compare", "{d}", "--out", "{d}/../cmp"],
])  # fmt: skip
def test_a_run_directory_naming_code_is_refused_and_runs_nothing(hostile, argv, capsys):
    out, marker = hostile
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main([a.format(d=out) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "os:system" in err[0] and "--trust-code" in err[0], err
    assert not marker.exists()
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert not (out.parent / "cmp").exists()


def test_the_api_refuses_too(hostile):
    out, marker = hostile
    for call in (
        lambda: runner.evaluate_run_dir(out, episodes=1),
        lambda: runner.resume(out, episodes=8, progress=False),
        lambda: runner.load_run(out),
    ):
        with pytest.raises(UntrustedCode, match="trust_code=True"):
            call()
    assert not marker.exists()


def test_trusted_user_task_runs_load(user_run, capsys):
    assert main(["eval", str(user_run), "--episodes", "1", "--json"]) == 2
    assert "--trust-code" in capsys.readouterr().err
    assert main(["eval", str(user_run), "--episodes", "1", "--json", "--trust-code"]) == 0
    assert json.loads(capsys.readouterr().out)["env"] == f"{CORRIDOR}:make_corridor"
