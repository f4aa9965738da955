"""The worker side of a block: :func:`compute_block` trains one with the ordinary runner."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

from bicl.experiments import runner
from bicl.experiments.scale.blocks import Block, BlockResult, pack_dir, unpack


def compute_block(block: Block) -> BlockResult:
    """Train ``block`` here, in a scratch folder removed afterwards, and return its run
    directory (the worker side; writes nothing that outlives the call). A divergence is a
    result (``status="diverged"``: the run directory holds the last good checkpoint, as in
    process); any other error propagates."""
    t0 = time.perf_counter()
    scratch = Path(tempfile.mkdtemp(prefix="bicl-block-"))
    try:
        run_dir = scratch / "run"
        unpack(block.files, block.dirs, run_dir)
        status, error = "trained", ""
        try:
            if block.mode == "resume":
                results = runner.resume(
                    run_dir,
                    episodes=block.episodes,
                    progress=False,
                    trust_code=bool(block.kwargs.get("trust_code")),
                )
            elif block.mode == "train":
                results = runner.train(**block.kwargs, out=run_dir, progress=False)
            else:
                raise ValueError(f"unknown block mode {block.mode!r}")
            sha = results.params_sha256
        except runner.TrainingDiverged as err:
            status, error, sha = "diverged", str(err).replace(str(run_dir), block.shown_as), None
        files, dirs = pack_dir(run_dir)
        return BlockResult(
            files=files,
            dirs=dirs,
            status=status,
            error=error,
            params_sha256=sha,
            wall_s=round(time.perf_counter() - t0, 2),
            host=socket.gethostname(),
            pid=os.getpid(),
        )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
