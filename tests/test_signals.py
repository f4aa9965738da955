"""SIGTERM (what SLURM, Kubernetes and Ray send before a kill) and SIGINT sent to ``bicl train``
mid-training: the last completed chunk is checkpointed, one line says how to resume, the exit
code is 143 or 130, and resuming ends bit-identical to an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from bicl.experiments import runner

ENV = "route/N3_M3"
EPISODES = 320  # 20 evaluation points: the signal lands while training still has far to go
CONFIG = {
    "n_envs": 8, "eval_every": 16, "eval_episodes": 4, "batch_size": 16, "buffer_size": 256,
    "warmup": 32, "reference": False, "checkpoint_every": 100,
}  # fmt: skip
KW = dict(c=10.0, seeds=2, seed=0, overrides={"max_steps": 15}, config=CONFIG, progress=False)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "run"
    return runner.train(ENV, out=out, episodes=EPISODES, **KW).params_sha256


def _cli(out):
    args = [sys.executable, "-m", "bicl.cli", "train", "--env", ENV, "--c", "10", "--seeds", "2"]
    args += ["--episodes", str(EPISODES), "--out", str(out), "--set", "max_steps=15"]
    for k, v in CONFIG.items():
        args += ["--config", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
    return args + ["--no-progress"]


@pytest.mark.parametrize(("sig", "code", "said"), [
    (signal.SIGTERM, 143, "terminated (SIGTERM) at episode"),
    (signal.SIGINT, 130, "interrupted at episode"),
])  # fmt: skip
def test_a_signal_mid_training_checkpoints_and_the_resume_is_bit_identical(
    uninterrupted, tmp_path, sig, code, said
):
    out = tmp_path / "run"
    proc = subprocess.Popen(_cli(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = out / "metrics.jsonl"
    deadline = time.monotonic() + 300
    # wait for the third evaluation point: compiled, training, a chunk in flight
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 3 * 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and said in lines[0] and "--resume" in lines[0], err
    assert "Traceback" not in err
    stopped_at = int(lines[0].split("at episode ")[1].split()[0])
    assert 0 < stopped_at < EPISODES
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["episode"] == stopped_at
    assert not (out / "summary.json").exists()
    assert runner.resume(out, progress=False).params_sha256 == uninterrupted
