"""CLI: --set parsing, ``bicl reference``, ``bicl bench``, ``bicl demo``."""

from __future__ import annotations

import json

import pytest

from bicl.cli import main
from bicl.commands.common import make_env_from_args, parse_overrides
from bicl.errors import BiclError, InvalidParamError


def test_parse_overrides_json_and_strings():
    got = parse_overrides(["v_max=2", "zones=[[1, 2, 3, 4.5]]", "name=abc", "beta=0.5", "x="])
    assert got == {"v_max": 2, "zones": [[1, 2, 3, 4.5]], "name": "abc", "beta": 0.5, "x": ""}
    assert parse_overrides(None) == {} and parse_overrides([]) == {}
    assert parse_overrides(["flag=true", "r=Infinity"])["flag"] is True


@pytest.mark.parametrize("bad", [["v_max"], ["=3"], ["two words=1"], ["a=1", "a=2"]])
def test_parse_overrides_malformed(bad):
    with pytest.raises(BiclError) as info:
        parse_overrides(bad)
    assert "\n" not in str(info.value)


def test_make_env_from_args():
    env = make_env_from_args("route/N4_M4", ["v_max=2.0", "n_robots=3"])
    assert env.n_robots == 3 and env.params.v_max == 2.0
    with pytest.raises(InvalidParamError):
        make_env_from_args("route/N4_M4", ["nope=1"])


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_reference_json(capsys):
    # one robot keeps the exact optimum that `reference` also computes cheap
    argv = ["reference", "route/N3_M3", "--set", "n_robots=1", "--json", "--episodes", "3"]
    code, out, _ = _run(capsys, argv)
    assert code == 0
    lines = out.strip().splitlines()
    assert len(lines) == 1
    data = json.loads(lines[0])
    assert {"naive", "random", "naive_option"} <= set(data) and data["naive"] > data["random"]


def test_reference_no_optimum_uses_only_the_shipped_table(capsys):
    base = ["reference", "route/N3_M3", "--json", "--episodes", "2", "--no-optimum"]
    code, out, _ = _run(capsys, base)
    assert code == 0 and json.loads(out)["optimum"] == pytest.approx(-28.38, abs=1e-3)
    # one robot: not in the table, and --no-optimum does not solve it
    code, out, _ = _run(capsys, [*base, "--set", "n_robots=1"])
    assert code == 0 and json.loads(out)["optimum"] is None


@pytest.mark.parametrize(
    "argv",
    [
        ["reference", "route/NOPE"],
        ["reference", "route/N3_M3", "--set", "beta=1.5"],
        ["reference", "route/N3_M3", "--set", "v_max"],
        ["reference", "route/N3_M3", "--set", "n_robots=0"],
        ["bench", "env", "--env", "route/N3_M3", "--set", "speed=2"],
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, argv):
    code, out, err = _run(capsys, argv)
    assert code == 2 and out == ""
    assert err.startswith("bicl: error: ") and err.count("\n") == 1


def test_bench_json(capsys):
    argv = ["bench", "env", "--env", "route/N3_M3", "--batch", "16", "--steps", "10"]
    code, out, _ = _run(capsys, [*argv, "--reps", "1", "--json"])
    assert code == 0
    data = json.loads(out)
    assert {"jax_steps_per_s", "reference_steps_per_s", "ratio"} <= set(data)
    argv = ["bench", "solver", "--env", "route/N3_M3", "--batch", "16", "--reps", "1", "--json"]
    code, out, _ = _run(capsys, argv)
    assert code == 0 and json.loads(out)["solves_per_s"] > 0


def test_demo_refuses_non_empty_dir(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("x")
    code, _, err = _run(capsys, ["demo", "--out", str(tmp_path)])
    assert code == 2 and "not empty" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]  # nothing written


def test_demo_writes_pictures_and_summary(tmp_path, capsys, monkeypatch):
    import bicl.tasks.registry as registry

    monkeypatch.setattr(registry, "list_envs", lambda: ["route/N5_M4*"])
    out = tmp_path / "demo"
    code, text, _ = _run(capsys, ["demo", "--out", str(out), "--episodes", "2"])
    assert code == 0 and "route/N5_M4*" in text
    names = sorted(p.name for p in out.iterdir())
    assert names == ["comm_networks.png", "route_N5_M4s.png", "summary.json"]
    summary = json.loads((out / "summary.json").read_text())["route/N5_M4*"]
    assert summary["naive"] > summary["random"] and summary["solver_solves_per_s"] > 0
    assert (out / "route_N5_M4s.png").read_bytes()[:4] == b"\x89PNG"
