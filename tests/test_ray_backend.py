"""The Ray backend (issue 18) on a real local cluster (a Ray head on 127.0.0.1, 2 CPUs): a
reproduce grid and ``bicl train`` / ``--resume`` give the in-process backend's parameters,
summaries and metrics bit for bit, a worker killed mid-grid loses no cell, the driver alone
writes run directories, and a missing Ray is a one-line error (exit 2) that writes nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import jax
import pytest

from bicl.files import WRITER_LOCK

ray = pytest.importorskip("ray")

from bicl.bench.scale import bench_target, cell_fingerprint, kill_one_worker  # noqa: E402
from bicl.cli import main  # noqa: E402
from bicl.experiments.scale.blocks import install_run_dir, pack_dir, unpack  # noqa: E402
from bicl.experiments.scale.ray_backend import RayBackend, worker_env  # noqa: E402
from bicl.reproduce.experiments import Settings  # noqa: E402
from bicl.reproduce.run import run_grid  # noqa: E402

SETTINGS = Settings(
    quick=True,
    seeds=2,
    episodes=32,
    config={
        "eval_every": 16,
        "eval_episodes": 4,
        "batch_size": 16,
        "buffer_size": 256,
        "warmup": 32,
        "updates_per_step": 1,
    },
    overrides={"max_steps": 15},
)
TINY_TRAIN = [
    "--env", "route/N3_M3", "--c", "10", "--seeds", "2", "--set", "max_steps=15",
    "--config", "eval_every=16", "--config", "eval_episodes=4", "--config", "batch_size=16",
    "--config", "buffer_size=256", "--config", "warmup=32", "--config", "updates_per_step=1",
    "--config", "reference=false", "--no-progress",
]  # fmt: skip


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A local Ray head on the loopback address with 2 CPUs for the module, and a persistent
    XLA cache that the workers share (the backend hands them the driver's)."""
    from jax.experimental.compilation_cache import compilation_cache as cc

    before = jax.config.jax_compilation_cache_dir
    min_time = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_compilation_cache_dir", str(tmp_path_factory.mktemp("jax-cache")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    cc.reset_cache()
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level="warning",
        log_to_driver=False,
    )
    yield
    ray.shutdown()
    jax.config.update("jax_compilation_cache_dir", before)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_time)
    cc.reset_cache()


def test_grid_on_ray_is_identical_and_survives_a_killed_worker(cluster, tmp_path):
    # two cells of one program: in process the second reuses the first's compiled program,
    # on Ray each worker compiles its own; the numbers must not care
    target = bench_target(("N3_M3",), ("bicl",), cs=(0.0, 10.0))
    cells = target.cells(SETTINGS)
    local = run_grid([target], SETTINGS, tmp_path / "local", progress=False)
    assert [r["status"] for r in local.records] == ["trained", "trained"]

    # joins the module's cluster and leaves it running; 1 CPU a task: both cells at once
    backend = RayBackend(cpus_per_block=1)
    stop = threading.Event()
    killed = []
    killer = threading.Thread(
        target=lambda: killed.append(
            kill_one_worker(target.name, stop, backend.session, delay_s=0.5)
        )
    )
    killer.start()
    try:
        remote = run_grid([target], SETTINGS, tmp_path / "ray", progress=False, backend=backend)
    finally:
        stop.set()
        killer.join()
    assert ray.is_initialized()
    # a worker really died mid-cell, and its cell was trained again by another worker
    assert killed[0] is not None, "no worker was seen training a cell"
    by_cell = {f"{r['target']}/{r['cell']}": r for r in remote.records}
    retried = by_cell[killed[0]["task"].removeprefix("ray::")]
    assert retried["status"] == "trained"
    assert int(retried["worker"].split(":")[1]) != killed[0]["pid"]
    assert [r["status"] for r in remote.records] == ["trained", "trained"]
    for cell in cells:
        a = cell_fingerprint(tmp_path / "local" / cell.path)
        b = cell_fingerprint(tmp_path / "ray" / cell.path)
        assert a["params_sha256"] == b["params_sha256"], cell.path
        assert a == b, cell.path

    # the driver wrote the same run directories, nothing half-done or hidden beside them
    def names(folder):  # the in-process writer's released lock file aside
        return sorted(p.name for p in folder.iterdir() if p.name != WRITER_LOCK)

    for cell in cells:
        assert names(tmp_path / "ray" / cell.path) == names(tmp_path / "local" / cell.path)
    assert names(tmp_path / "ray" / target.name) == sorted([c.name for c in cells] + ["grid.json"])
    grid = json.loads((tmp_path / "ray" / target.name / "grid.json").read_text())
    assert [c["status"] for c in grid["cells"]] == ["trained", "trained"]
    # run again: every cell is finished, nothing trains
    again = run_grid([target], SETTINGS, tmp_path / "ray", progress=False, backend=backend)
    assert [r["status"] for r in again.records] == ["done", "done"]


def test_train_and_resume_on_ray_match_in_process(cluster, tmp_path, capsys):
    assert main(["train", *TINY_TRAIN, "--episodes", "32", "--out", str(tmp_path / "a")]) == 0
    # 16 episodes on Ray, then resumed to 32 on Ray: the uninterrupted run's parameters
    argv = ["train", *TINY_TRAIN, "--episodes", "16", "--out", str(tmp_path / "b")]
    assert main([*argv, "--backend", "ray"]) == 0
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["episodes"] == 16
    resume = ["train", "--resume", str(tmp_path / "b"), "--episodes", "32", "--backend", "ray"]
    assert main(resume) == 0
    out = capsys.readouterr().out
    a, b = cell_fingerprint(tmp_path / "a"), cell_fingerprint(tmp_path / "b")
    assert a["params_sha256"] == b["params_sha256"]
    assert a["params_sha256"][:16] in out
    assert a["metrics"] == b["metrics"]
    config = json.loads((tmp_path / "b" / "config.json").read_text())
    assert [r["to_episode"] for r in config["resumed"]] == [32]
    # the run directory Ray wrote resumes in process too (nothing in it needs the worker's)
    assert main(["train", "--resume", str(tmp_path / "b"), "--episodes", "48"]) == 0
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["episodes"] == 48


def test_install_swaps_run_entries_and_keeps_the_rest(tmp_path):
    src = tmp_path / "src"
    (src / "checkpoints" / "ep_1" / "state").mkdir(parents=True)
    (src / "checkpoints" / "ep_1" / "state" / "x").write_bytes(b"new state")
    (src / "summary.json").write_text('{"episodes": 1}')
    (src / "stray.txt").write_text("not a run entry")
    files, dirs = pack_dir(src)
    assert sorted(files) == ["checkpoints/ep_1/state/x", "summary.json"]
    dst = tmp_path / "dst"
    (dst / "checkpoints" / "ep_0").mkdir(parents=True)
    (dst / "metrics.csv").write_text("old")
    (dst / "notes.md").write_text("the user's")
    install_run_dir(dst, files, dirs)
    assert sorted(p.name for p in dst.iterdir()) == ["checkpoints", "notes.md", "summary.json"]
    assert [p.name for p in (dst / "checkpoints").iterdir()] == ["ep_1"]
    assert (dst / "checkpoints" / "ep_1" / "state" / "x").read_bytes() == b"new state"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "src"]  # no staging left
    for bad in ("../evil", "/etc/passwd", "stray.txt"):
        with pytest.raises(ValueError, match="outside a run directory"):
            unpack({bad: b""}, (), tmp_path / "x")


def test_worker_env_keeps_the_layout_and_the_users_flags():
    env = worker_env(2, 1, {"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type="})
    assert env["JAX_NUM_CPU_DEVICES"] == "2" and env["OMP_NUM_THREADS"] == "1"
    assert env["XLA_FLAGS"].split() == [
        "--xla_cpu_experimental_ynn_fusion_type=",
        "--xla_cpu_multi_thread_eigen=false",
    ]
    mine = worker_env(4, 2, {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=true"}, ("/c", 0))
    assert mine["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"
    assert mine["JAX_COMPILATION_CACHE_DIR"] == "/c"


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--env", "route/N3_M3", "--backend", "ray"],
        ["train", "--resume", "OUT", "--backend", "ray"],
        ["reproduce", "table1", "--quick", "--backend", "ray"],
    ],
)
def test_missing_ray_one_line_exit_2_nothing_written(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    out = tmp_path / "out"
    argv = [str(out) if a == "OUT" else a for a in argv]
    argv += [] if "--resume" in argv else ["--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'bicl[ray]'" in err[0]
    assert not out.exists()


def test_address_needs_the_ray_backend(tmp_path, capsys):
    argv = ["train", "--env", "route/N3_M3", "--out", str(tmp_path / "o"), "--address", "x:1"]
    assert main(argv) == 2
    assert "--address needs --backend ray" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_in_process_backend_never_imports_ray():
    code = (
        "import sys, bicl.cli, bicl.commands.train, bicl.commands.reproduce, "
        "bicl.reproduce.run, bicl.experiments.runner\n"
        "from bicl.experiments.scale.cli import backend_of\n"
        "import argparse\n"
        "assert backend_of(argparse.Namespace(backend='local', address=None)) is None\n"
        "assert 'ray' not in sys.modules, 'ray imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})
