"""Run-directory files: written with the mode the umask gives (readable by the group where the
umask allows, not 0600), ``latest.json`` confined to the run's own checkpoint folders, and a
damaged newest checkpoint answered by the previous kept one, resuming bit-identically."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys

import pytest

from bicl.errors import BiclError
from bicl.experiments import runner
from bicl.files import atomic_write_text

ENV = "route/N3_M3"
CONFIG = {
    "n_envs": 8, "eval_every": 16, "eval_episodes": 4, "batch_size": 16, "buffer_size": 256,
    "warmup": 32, "reference": False, "checkpoint_every": 1, "keep_checkpoints": 2,
}  # fmt: skip
KW = dict(c=10.0, seeds=2, seed=0, overrides={"max_steps": 15}, config=CONFIG, progress=False)


def test_files_take_the_umask_mode(tmp_path):
    code = (
        "import os, sys; os.umask(int(sys.argv[2], 8)); "
        "from bicl.files import atomic_write_text; atomic_write_text(sys.argv[1], 'x')"
    )
    for umask, mode in (("022", 0o644), ("002", 0o664), ("077", 0o600)):
        path = tmp_path / f"f{umask}"
        subprocess.run([sys.executable, "-c", code, str(path), umask], check=True)
        assert stat.S_IMODE(path.stat().st_mode) == mode, (umask, oct(path.stat().st_mode))
    atomic_write_text(tmp_path / "here", "y")  # this process's umask, whatever it is
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE((tmp_path / "here").stat().st_mode) == 0o666 & ~mask


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    full = runner.train(ENV, out=root / "full", episodes=64, **KW).params_sha256
    runner.train(ENV, out=root / "half", episodes=48, **KW)
    return root, full


@pytest.mark.parametrize("name", ["../../elsewhere", "/etc", "ep_1", 7, None])
def test_latest_json_names_only_a_checkpoint_of_this_run(runs, tmp_path, name):
    root, _ = runs
    out = tmp_path / "run"
    shutil.copytree(root / "half", out)
    latest = out / "checkpoints" / "latest.json"
    latest.write_text(json.dumps({**json.loads(latest.read_text()), "name": name}))
    with pytest.raises(BiclError, match="not a checkpoint of this run directory"):
        runner.resume(out, episodes=64, progress=False)


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_one(runs, tmp_path, capsys):
    root, full = runs
    out = tmp_path / "run"
    shutil.copytree(root / "half", out)
    newest = json.loads((out / "checkpoints" / "latest.json").read_text())["name"]
    for f in (out / "checkpoints" / newest / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"damaged")
    res = runner.resume(out, episodes=64, progress=False)
    assert "continuing from the previous checkpoint ep_000000032" in capsys.readouterr().err
    assert res.params_sha256 == full


def test_resume_of_a_finished_run_repairs_its_metrics_and_records_what_it_did(runs, tmp_path):
    root, _ = runs
    out = tmp_path / "run"
    shutil.copytree(root / "half", out)
    good = (out / "metrics.jsonl").read_text()
    (out / "metrics.jsonl").write_text(good[: len(good) // 3] + "\x00garbage")
    runner.resume(out, progress=False)  # nothing to train: 48 of 48 episodes done
    assert (out / "metrics.jsonl").read_text() == good
    record = json.loads((out / "config.json").read_text())["resumed"]
    assert [(r["from_episode"], r["to_episode"]) for r in record] == [(48, 48)]
