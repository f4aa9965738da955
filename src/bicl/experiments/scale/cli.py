"""The command-line options that choose where a training runs: ``--backend`` and
``--address`` (shared by ``bicl train`` and ``bicl reproduce``)."""

from __future__ import annotations

from typing import Any


def add_backend_arguments(parser, unit: str) -> None:
    """Add ``--backend {local,ray}`` and ``--address`` to ``parser``; ``unit`` says what one
    Ray task trains."""
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help=f"where to train: local (this process, the default) or ray ({unit} per Ray task; "
        "needs pip install 'bicl[ray]'; docs/scale.md)",
    )
    parser.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: the cluster to join (e.g. HEAD_IP:6379); default: start Ray "
        "on this machine",
    )


def backend_of(args) -> Any:
    """The backend ``args`` ask for: None for local (nothing imported), a
    :class:`~bicl.experiments.scale.ray_backend.RayBackend` (not started yet) for ray. A missing
    Ray or an
    ``--address`` without ``--backend ray`` is a one-line ``BiclError``."""
    from bicl.experiments.scale.ray_backend import make_backend  # lazy: ray is optional

    return make_backend(args.backend, args.address)
