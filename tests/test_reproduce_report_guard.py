"""``bicl reproduce`` replaces only a REPORT.md it wrote itself: a foreign one at the top of
``--out`` is refused with one line and exit 2 (nothing trained or written) unless ``--force``."""

from __future__ import annotations

from bicl.cli import main
from bicl.reproduce.report import REPORT_TITLE, check_report_is_ours


def test_a_foreign_report_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "REPORT.md").write_text("# my own notes\n")
    argv = ["reproduce", "table1", "--quick", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not written by bicl reproduce" in err[0] and "--force" in err[0]
    assert [p.name for p in out.iterdir()] == ["REPORT.md"]
    assert (out / "REPORT.md").read_text() == "# my own notes\n"


def test_its_own_report_and_force_pass(tmp_path):
    (tmp_path / "REPORT.md").write_text(f"{REPORT_TITLE}\n\nold numbers\n")
    check_report_is_ours(tmp_path, force=False)
    (tmp_path / "REPORT.md").write_text("foreign\n")
    check_report_is_ours(tmp_path, force=True)
    check_report_is_ours(tmp_path / "absent", force=False)
