"""report.md of a baseline run (one group of seeds, no c, no group members)."""

from __future__ import annotations

from bicl.experiments.report import headers, run_report_markdown, table_rows


def _baseline_summary() -> dict:
    entry = {
        "seeds": 3,
        "t_reward_mean": -4.5,
        "t_reward_ci95": [-10.0, -4.5],
        "rl_reward_mean": -4.5,
        "r_gap_mean": 0.0,
        "optimality_gap": 0.385,
        "convergence_episode": None,
    }
    return {
        "env": "graph/dense_3_5/0",
        "algo": "qmix",
        **entry,
        "episodes": 3000,
        "eval_points": 16,
        "wall_s": 12.0,
        "params_sha256": "ab",
        "runs": [],
        "reference": {"naive": -10.0, "random": -93.08, "optimum": -3.25, "episodes": 30},
        "plots": {},
    }


def test_baseline_report_has_no_env_column_and_compares_with_its_naive_team():
    summary = _baseline_summary()
    config = {"train": {"eval_every": 200, "eval_episodes": 30}}
    assert headers(summary)[0] == "seeds"
    assert table_rows(summary) == [
        ["3", "-4.50", "[-10.00, -4.50]", "-4.50", "0.00", "38.5%", "not yet"]
    ]
    text = run_report_markdown(summary, config)
    assert "# Training report: qmix on graph/dense_3_5/0" in text
    assert "| 3 | -4.50 | [-10.00, -4.50] |" in text
    assert "T-Reward +5.50 vs naive." in text and "random team **-93.08**" in text
