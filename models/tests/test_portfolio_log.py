"""The PBS debug-log summary on hand-written log lines (the format of tracing's fmt layer)."""

import math

import pytest

from data.portfolio_log import main, parse, summary

LINES = [
    "2026-12-15T10:01:39.906278Z DEBUG decoders::pbs: portfolio step=0 mu=[1.0, 3.0] "
    "sigma=[1.0, 2.0] weights=[0.75, 0.25] parents=[0, 0]",
    "2026-12-15T10:01:39.906278Z  WARN pbs: something else step=3",
    "2026-12-15T10:01:39.916278Z DEBUG decoders::pbs: portfolio step=1 mu=[2.0, 2.0, 5.0] "
    "sigma=[3.0, 3.0, 1.0] weights=[0.0, 0.5, 0.5] parents=[0, 1, 1]",
    "2026-12-15T10:01:40.906278Z DEBUG decoders::pbs: portfolio step=0 mu=[0.0] "
    "sigma=[1.0] weights=[1.0] parents=[0]",
]


def test_parse_numbers_plans_by_step_zero():
    ps = parse(LINES)
    assert [(p.plan, p.step, len(p.mu)) for p in ps] == [(0, 0, 2), (0, 1, 3), (1, 0, 1)]


def test_summary_by_hand():
    # mu (1, 3): sd 1; sigma^2 (1, 4): sd 1.5; two points correlate perfectly; weights
    # (0.75, 0.25): effective size 1 / 0.625 = 1.6, w'mu 1.5, the highest mu holds 0.25.
    s = summary(parse(LINES)[0])
    assert s["sd_mu"] == 1.0 and s["sd_var"] == 1.5
    assert s["corr"] == pytest.approx(1.0)
    assert s["effective_size"] == pytest.approx(1.6)
    assert s["held_mu"] == 1.5 and s["best_mu_weight"] == 0.25
    assert s["top"][0] == (0.75, 1.0, 1.0)
    # One candidate: no correlation.
    assert math.isnan(summary(parse(LINES)[2])["corr"])


def test_cli_refuses_a_log_without_portfolios(tmp_path, capsys):
    log = tmp_path / "pbs.log"
    log.write_text("nothing here\n")
    with pytest.raises(SystemExit):
        main([str(log)])
    assert "no portfolio lines" in capsys.readouterr().err
