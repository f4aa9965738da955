"""Blocks as Ray tasks: ``bicl train / reproduce --backend ray [--address ADDR]``.

:class:`RayBackend` connects to a cluster (``address``) or starts Ray on this machine, and runs
each :class:`~bicl.experiments.scale.blocks.Block` as a task of
:func:`~bicl.experiments.scale.blocks.compute_block`
with the resources it needs (``num_cpus``; ``num_gpus`` where the cluster has GPUs). A task
whose worker dies (killed, out of memory, a lost node) is run again, up to ``max_retries``
times; an error raised by the training itself is not (it would fail the same way again).

Identical results: a worker trains with the driver's device layout, one CPU device per device
the driver has (``JAX_NUM_CPU_DEVICES``), because a run's numbers depend on how many devices
its plan is split over (``docs/performance.md``, "Runs split over every device"). Its thread
settings (:func:`worker_env`) keep tasks sharing a machine from fighting over cores; they were
checked not to change a bit (``docs/scale.md``).
"""

from __future__ import annotations

import os
import uuid
import warnings
from collections.abc import Iterable, Iterator
from typing import Any

from bicl._xla import SINGLE_THREAD_OPS
from bicl.errors import BiclError
from bicl.experiments.scale.blocks import Block, BlockResult
from bicl.experiments.scale.worker import compute_block


class BackendUnavailable(BiclError):
    """``--backend ray`` without Ray installed (the CLI prints it and exits with code 2)."""


def require_ray():
    """The ``ray`` module, or :class:`BackendUnavailable` naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise BackendUnavailable(
            "--backend ray needs Ray, which is not installed: pip install 'bicl[ray]'"
        ) from None
    return ray


def local_layout() -> int:
    """CPU devices of this process (``import bicl`` makes one per core unless the user set a
    count): the layout every worker copies."""
    import jax

    return len(jax.devices("cpu"))


def worker_env(
    devices: int, cpus: int, environ: dict[str, str] | None = None, cache: tuple | None = None
) -> dict[str, str]:
    """Environment variables of a worker process: ``devices`` CPU devices (the driver's
    layout), the driver's XLA flags plus one thread per XLA op, ``cpus`` threads for
    OpenMP/BLAS (NumPy's reference teams and statistics), and the driver's persistent
    compilation cache (``cache`` = (folder, minimum compile seconds)) when it has one."""
    environ = dict(os.environ if environ is None else environ)
    flags = environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:  # a user's own choice stays
        flags = f"{flags} {SINGLE_THREAD_OPS}".strip()
    env = {
        "XLA_FLAGS": flags,
        "JAX_NUM_CPU_DEVICES": str(devices),
        **{k: str(cpus) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
    }
    if cache is not None and cache[0]:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache[0])
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(cache[1])
    return env


def _compile_cache() -> tuple | None:
    import jax

    folder = jax.config.jax_compilation_cache_dir
    return (folder, jax.config.jax_persistent_cache_min_compile_time_secs) if folder else None


class RayBackend:
    """Runs blocks on a Ray cluster (``address``, e.g. ``ray://head:10001`` or ``head:6379``;
    None: start Ray on this machine with ``num_cpus`` CPUs, default all of them).

    Each task asks for ``cpus_per_block`` CPUs, by default one per CPU device of its layout
    (``devices``, default the driver's), the threads its program runs, capped at the largest
    node's CPUs; and, where the cluster has GPUs, ``gpus_per_block`` (default 1 there, 0
    elsewhere; then 1 CPU). A task whose worker dies is run again up to ``max_retries`` times.
    Use it as a context manager (``with RayBackend() as b``) or call :meth:`start` /
    :meth:`shutdown`; a Ray session that was already up when it started is left running."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        cpus_per_block: float | None = None,
        gpus_per_block: float | None = None,
        max_retries: int = 3,
        devices: int | None = None,
    ):
        self._ray = require_ray()  # first: a missing Ray is a one-line error, nothing written
        if num_cpus is not None and num_cpus < 1:
            raise BiclError(f"num_cpus must be >= 1, got {num_cpus}")
        if (cpus_per_block is not None and cpus_per_block <= 0) or max_retries < 0:
            raise BiclError("cpus_per_block must be > 0 and max_retries >= 0")
        self.address, self.num_cpus = address, num_cpus
        self.cpus_per_block, self.gpus_per_block = cpus_per_block, gpus_per_block
        self.max_retries = max_retries
        self.devices = devices
        self._owned = False
        self._task = None
        self.session = uuid.uuid4().hex

    # -- session ----------------------------------------------------------------------------

    def start(self) -> RayBackend:
        """Connect to (or start) Ray and prepare the task; idempotent."""
        if self._task is not None:
            return self
        ray = self._ray
        if not ray.is_initialized():
            common = {"logging_level": "warning", "log_to_driver": False}
            try:
                with warnings.catch_warnings():
                    # Ray starts its processes with fork + exec, which JAX's fork warning cannot
                    # tell from a bare fork
                    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
                    if self.address:
                        ray.init(address=self.address, **common)
                    else:  # a new local instance, loopback only, without the dashboard
                        ray.init(
                            address="local",
                            num_cpus=self.num_cpus or len(os.sched_getaffinity(0)),
                            include_dashboard=False,
                            _node_ip_address="127.0.0.1",
                            **common,
                        )
            except (ConnectionError, RuntimeError, ValueError) as err:
                first = str(err).strip().splitlines()[0] if str(err).strip() else type(err)
                where = self.address or "this machine"
                raise BiclError(f"cannot start Ray on {where}: {first}") from None
            self._owned = True
        gpus = self.gpus_per_block
        if gpus is None:
            gpus = 1 if ray.cluster_resources().get("GPU", 0) > 0 else 0
        devices = self.devices or local_layout()
        cpus = self.cpus_per_block
        if cpus is None:  # a block runs one thread per device; more than a node has never runs
            largest = max(
                (n["Resources"].get("CPU", 0) for n in ray.nodes() if n.get("Alive")), default=1
            )
            cpus = 1 if gpus else max(1, min(devices, int(largest)))
        env = worker_env(devices, max(int(cpus), 1), cache=_compile_cache())
        env["BICL_RAY_SESSION"] = self.session  # tells this backend's workers from others
        self.layout = {"devices": devices, "cpus_per_block": cpus, "gpus": gpus}
        self._options = {
            "num_cpus": cpus,
            "num_gpus": gpus,
            "max_retries": self.max_retries,
            "retry_exceptions": False,  # a training error is deterministic: it would fail again
            "runtime_env": {"env_vars": env},
        }
        self._task = ray.remote(compute_block)
        return self

    def shutdown(self) -> None:
        """Disconnect (and stop the local instance) if :meth:`start` began the session."""
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned, self._task = False, None

    def __enter__(self) -> RayBackend:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # -- tasks ------------------------------------------------------------------------------

    def submit(self, block: Block, name: str = "bicl-block") -> Any:
        """Start ``block`` as a task; returns its handle (a Ray object reference)."""
        self.start()
        return self._task.options(name=name, **self._options).remote(block)

    def as_completed(
        self, handles: Iterable[Any]
    ) -> Iterator[tuple[Any, BlockResult | None, BaseException | None]]:
        """``(handle, result, None)`` or ``(handle, None, error)`` for each task as it ends;
        ``error`` is the training's own exception where Ray can rebuild it, else Ray's
        (a worker that died more than ``max_retries`` times, for one)."""
        ray = self._ray
        pending = list(handles)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield done[0], ray.get(done[0]), None
            except ray.exceptions.RayTaskError as err:
                cause = getattr(err, "cause", None)
                yield done[0], None, cause if isinstance(cause, BaseException) else err
            except ray.exceptions.RayError as err:
                yield done[0], None, err

    def cancel(self, handles: Iterable[Any]) -> None:
        """Stop tasks that have not ended (their results are dropped, nothing was written)."""
        for handle in handles:
            try:
                self._ray.cancel(handle, force=True)
            except Exception:  # already finished or gone: nothing to stop
                pass

    def run(self, block: Block, name: str = "bicl-block") -> BlockResult:
        """Run one block and return its result (its error raised)."""
        ((_, result, error),) = list(self.as_completed([self.submit(block, name)]))
        if error is not None:
            raise error
        return result


def make_backend(name: str, address: str | None = None) -> RayBackend | None:
    """The backend a command line names: ``local`` (None: in this process, as always) or
    ``ray``. ``address`` belongs to ``ray`` only. Raises :class:`BackendUnavailable` when Ray
    is missing, before anything is written."""
    if name == "local":
        if address:
            raise BiclError("--address needs --backend ray")
        return None
    if name != "ray":
        raise BiclError(f"unknown --backend {name!r}; choose local or ray")
    return RayBackend(address)
