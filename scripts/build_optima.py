"""Compute exact optima and merge them into the shipped table ``src/bicl/data/optima.json``.

    python scripts/build_optima.py route/N3_M3 graph/dense_3_10/0 ...
    python scripts/build_optima.py --config dense_3_10        # its 15 frozen graphs

Each entry is keyed by ``bicl.analysis.optimum.params_digest`` and written as soon as it is solved,
so
an interrupted build keeps what it finished, and builds may run side by side (each merges its
entries into the file under a lock). Instances that are too large are reported and
skipped. Limits: ``--max-pairs`` / ``--max-evals`` (defaults: the library's). An instance
beyond the library's default limits also keeps its optimal plan (its moves and the solve's
sizes), so ``bicl compare`` and ``bicl optimum`` can show it without solving again
(``bicl.analysis.optimum.shipped_optimum``). ``--replace`` solves entries already in the table
again.

    python scripts/build_optima.py --rekey

re-keys every entry by its instance's digest under the current code, without solving. Use it
only after a change that leaves every instance's dynamics and rewards alone (e.g. a preset's
observation model, which the digest ignores, or the digest's own definition); re-solve an
entry whenever its task changed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import bicl
from bicl.analysis.optimum import (
    MAX_EVALS,
    MAX_PAIRS,
    MAX_STATES,
    exact_optimum,
    params_digest,
    plan_entry,
)
from bicl.errors import TooLargeError

TABLE = Path(__file__).resolve().parents[1] / "src" / "bicl" / "data" / "optima.json"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--config", action="append", default=[], help="e.g. dense_3_10 (15 graphs)")
    ap.add_argument("--max-pairs", type=int, default=MAX_PAIRS)
    ap.add_argument("--max-evals", type=int, default=MAX_EVALS)
    ap.add_argument("--rekey", action="store_true", help="re-key entries by name, no solving")
    ap.add_argument("--replace", action="store_true", help="solve entries in the table again")
    args = ap.parse_args(argv)
    if args.rekey:
        return rekey()
    names = list(args.names) + [f"graph/{c}/{i}" for c in args.config for i in range(15)]
    for name in names:
        env = bicl.make(name)
        digest = params_digest(env)
        table = json.loads(TABLE.read_text()) if TABLE.exists() else {}  # a build beside us
        done = {e["name"] for e in table.values()}
        if digest in table and not args.replace:
            print(f"{name}: in the table ({table[digest]['team_return']})")
            continue
        if name in done and digest not in table:
            print(f"{name}: table entry has another digest; replacing it")
            table = {k: v for k, v in table.items() if v["name"] != name}
        t0 = time.perf_counter()
        try:
            res = exact_optimum(env, max_pairs=args.max_pairs, max_evals=args.max_evals)
        except TooLargeError as err:
            print(f"{name}: too large ({err})")
            continue
        wall = time.perf_counter() - t0
        entry = {"name": name, "team_return": float(res.team_return), "wall_s": wall}
        if res.n_states > MAX_STATES or res.n_pairs > MAX_PAIRS or res.n_evals > MAX_EVALS:
            entry["plan"] = plan_entry(res)
        table = merge(digest, entry)
        print(f"{name}: {res.team_return:.4f} in {wall:.1f} s", flush=True)
    return 0


def merge(digest: str, entry: dict) -> dict:
    """The table on disk with ``entry`` set (and any other entry of its name dropped), written
    back under a lock, so builds running side by side keep each other's entries."""
    import fcntl

    with open(TABLE.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        table = json.loads(TABLE.read_text()) if TABLE.exists() else {}
        table = {k: v for k, v in table.items() if v["name"] != entry["name"]}
        table[digest] = entry
        write(table)
    return table


def write(table: dict) -> None:
    """The table, sorted by name, replacing the shipped file atomically."""
    tmp = TABLE.with_suffix(".tmp")
    tmp.write_text(
        json.dumps(dict(sorted(table.items(), key=lambda kv: kv[1]["name"])), indent=1) + "\n"
    )
    os.replace(tmp, TABLE)


def rekey() -> int:
    """Every entry under its instance's current digest (values unchanged)."""
    table = json.loads(TABLE.read_text())
    new = {params_digest(bicl.make(e["name"])): e for e in table.values()}
    if len(new) != len(table):
        print(f"{len(table) - len(new)} entries now share a digest; nothing written")
        return 1
    moved = sum(k not in table for k in new)
    write(new)
    print(f"{moved} of {len(new)} entries re-keyed")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
