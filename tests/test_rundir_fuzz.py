"""Damaged run directories (the files a user may truncate, hand-edit or mis-encode): reading one
back (``load_run``: eval, compare and --resume all start there) either works or raises a
one-line ``BiclError``, never another exception; the CLI answers with exit 2 and one line."""

from __future__ import annotations

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bicl.cli import main
from bicl.errors import BiclError
from bicl.experiments import runner

ENV = "route/N3_M3"
CONFIG = {
    "n_envs": 4, "eval_every": 4, "eval_episodes": 2, "batch_size": 8, "buffer_size": 64,
    "warmup": 8, "reference": False,
}  # fmt: skip
FILES = ("config.json", "checkpoints/latest.json", "history")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz") / "run"
    runner.train(ENV, out=out, episodes=4, c=1.0, seeds=1, overrides={"max_steps": 8},
                 config=CONFIG, progress=False)  # fmt: skip
    return out


def _path(out, which):
    if which == "history":
        name = json.loads((out / "checkpoints" / "latest.json").read_text())["name"]
        return out / "checkpoints" / name / "history.json"
    return out / which


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 10**12) | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=3),
    max_leaves=6,
)  # fmt: skip


def _paths(value, prefix=()):
    """Every key path into nested dicts and lists of ``value``."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


def _mutate(data, path, how, new):
    if not path:
        return new
    parent = data
    for k in path[:-1]:
        parent = parent[k]
    if how == "delete":
        del parent[path[-1]]
    else:
        parent[path[-1]] = new
    return data


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture],
          deadline=None)  # fmt: skip
@given(which=st.sampled_from(FILES), kind=st.sampled_from(["bytes", "json"]), data=st.data())
def test_a_damaged_file_is_read_back_or_refused_on_one_line(run_dir, tmp_path_factory, which,
                                                            kind, data):  # fmt: skip
    out = tmp_path_factory.mktemp("case") / "run"
    shutil.copytree(run_dir, out)
    path = _path(out, which)
    raw = path.read_bytes()
    if kind == "bytes":  # truncated, or bytes that are not UTF-8
        cut = data.draw(st.integers(0, len(raw) - 1))
        tail = data.draw(st.sampled_from([b"", b"\xff\xfe", b"\x80garbage", b"\x00"]))
        path.write_bytes(raw[:cut] + tail)
    else:  # valid JSON, wrong content: a key removed, or a value of another type
        doc = json.loads(raw)
        where = data.draw(st.sampled_from(list(_paths(doc))))
        how = data.draw(st.sampled_from(["delete", "replace"])) if where else "replace"
        path.write_text(json.dumps(_mutate(doc, where, how, data.draw(JSON))))
    try:
        runner.load_run(out)
    except BiclError as err:
        assert "\n" not in str(err).strip(), str(err)


@pytest.mark.parametrize("damage", [
    lambda cfg: cfg.update(train="x"),
    lambda cfg: cfg["env"].pop("params"),
    lambda cfg: cfg.update(seeds="three"),
    lambda cfg: cfg.update(env=[1, 2]),
    None,  # not UTF-8
])  # fmt: skip
def test_the_cli_answers_a_damaged_config_with_one_line(run_dir, tmp_path, damage, capsys):
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    path = out / "config.json"
    if damage is None:
        path.write_bytes(b"\xff\xfe{" + path.read_bytes()[1:])
    else:
        cfg = json.loads(path.read_text())
        damage(cfg)
        path.write_text(json.dumps(cfg))
    assert main(["eval", str(out), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("bicl: error: "), err
    assert "Traceback" not in err


def test_os_errors_are_one_line_naming_the_path(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    argv = ["train", "--env", ENV, "--out", str(blocker / "run"), "--episodes", "200",
            "--no-progress"]  # fmt: skip
    assert main(argv) == 2  # the run directory's parent is a file
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(blocker) in err, err
    long = tmp_path / ("n" * 300)
    assert main(["train", "--env", ENV, "--out", str(long), "--episodes", "200"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "name too long" in err.lower(), err
