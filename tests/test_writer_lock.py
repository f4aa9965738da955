"""One writer per run directory (``bicl.files.writer_lock``): while a live process holds a run
directory, a second ``bicl train`` (even with ``--force``) or ``--resume`` exits 2 with one line
naming the holder's pid and leaves every file as it was; the lock ends with its process (a
killed writer leaves no stale lock), and a finished run's lock does not count as content."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import textwrap

import pytest

from bicl.cli import main
from bicl.errors import BiclError
from bicl.experiments import runner
from bicl.files import WRITER_LOCK, FolderInUse, writer_lock

ENV = "route/N3_M3"
CONFIG = {
    "n_envs": 8, "eval_every": 16, "eval_episodes": 4, "batch_size": 16, "buffer_size": 256,
    "warmup": 32, "reference": False,
}  # fmt: skip
KW = dict(c=10.0, seeds=2, seed=0, overrides={"max_steps": 15}, config=CONFIG, progress=False)

HOLD = textwrap.dedent(
    """
    import sys, time
    from bicl.files import writer_lock
    with writer_lock(sys.argv[1]):
        print("held", flush=True)
        sys.stdin.readline()
    """
)


def _snapshot(folder):
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != WRITER_LOCK
    }


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    runner.train(ENV, out=out, episodes=16, **KW)
    return out


def test_a_second_writer_exits_2_naming_the_holder_and_touches_nothing(finished, capsys):
    before = _snapshot(finished)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(finished)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUse, match=f"pid {holder.pid}"):
            runner.train(ENV, out=finished, episodes=16, force=True, **KW)
        with pytest.raises(FolderInUse, match=f"pid {holder.pid}"):
            runner.resume(finished, episodes=32, progress=False)
        for argv in (
            ["train", "--env", ENV, "--out", str(finished), "--force", "--episodes", "200"],
            ["train", "--resume", str(finished), "--episodes", "32"],
        ):
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"pid {holder.pid}" in err[0], err
        assert _snapshot(finished) == before
    finally:
        holder.communicate("\n", timeout=60)
    # the holder has ended: its lock with it
    with writer_lock(finished):
        pass


def test_a_killed_holder_leaves_no_lock(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert holder.stdout.readline().strip() == "held"
    holder.kill()
    holder.wait(timeout=60)
    assert (tmp_path / WRITER_LOCK).read_text().strip() == str(holder.pid)  # its pid stays
    with writer_lock(tmp_path):  # but not its lock
        assert (tmp_path / WRITER_LOCK).read_text().strip() != str(holder.pid)


def test_the_lock_file_alone_is_no_content_and_is_not_a_run_entry(finished, tmp_path):
    assert (finished / WRITER_LOCK).is_file()  # a finished run keeps its (released) lock file
    with writer_lock(tmp_path / "new"):
        pass
    # a folder holding only the lock file counts as empty: a new run needs no --force there
    runner.train(ENV, out=tmp_path / "new", episodes=16, **KW)
    with pytest.raises(BiclError, match="not empty"):
        runner.train(ENV, out=tmp_path / "new", episodes=16, **KW)


def test_a_refused_resume_of_a_non_run_dir_writes_nothing(tmp_path):
    with pytest.raises(BiclError):
        runner.resume(tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []
