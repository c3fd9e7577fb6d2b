"""The running / stalled split of PBS's portfolio series on hand-made episodes."""

import json

import numpy as np
import pytest

from data.stall_portfolios import main, split, summarize


def episode(run, stall, corr_run, corr_stall, gap_run, gap_stall):
    n = run + stall
    return {
        "reward": [5.0] * run + [-0.2] * stall,
        "portfolio_mu_sigma_corr": [corr_run] * run + [corr_stall] * stall,
        "predicted_return": [0.0] * n,
        "best_predicted_return": [gap_run] * run + [gap_stall] * stall,
    }


def test_split_at_the_stall_step():
    # Runs 300 steps then stalls for 700: the stall rule puts the cut at 300.
    p = split(episode(300, 700, -0.3, 0.9, 2.0, 20.0))
    assert p["stall"] == 300
    assert len(p["running"][0]) == 300 and len(p["stalled"][0]) == 700
    assert p["stalled"][0].mean() == pytest.approx(0.9)


def test_summary_pools_steps_and_never_stalled_episodes_count_as_running():
    # 1000 running steps at corr -0.4 / gap 1 plus 300 running at -0.3 / 2: running mean corr
    # (1000 * -0.4 + 300 * -0.3) / 1300, gap (1000 + 600) / 1300; stalled: 700 at 0.9 / 20.
    s = summarize([episode(1000, 0, -0.4, 0.0, 1.0, 0.0), episode(300, 700, -0.3, 0.9, 2.0, 20.0)])
    assert (s["episodes"], s["stalled_episodes"]) == (2, 1)
    assert s["running"]["steps"] == 1300
    assert s["running"]["corr"] == pytest.approx((1000 * -0.4 + 300 * -0.3) / 1300)
    assert s["running"]["gap"] == pytest.approx(1600 / 1300)
    assert s["stalled"] == {"steps": 700, "corr": pytest.approx(0.9), "gap": pytest.approx(20.0)}


def test_cli_reads_records_and_refuses_records_without_the_series(tmp_path, capsys):
    rec = tmp_path / "records"
    rec.mkdir()
    r = {"run_id": "a", "dataset": "d", "variant": "pbs", "series": episode(300, 700, -0.3, 0.9, 2.0, 20.0)}
    (rec / "x.jsonl").write_text(json.dumps(r) + "\n")
    main(["--records", str(tmp_path)])
    out = capsys.readouterr().out
    assert "| pbs | 1 | 1 | 300 | -0.30 | 2.0 | 700 | 0.90 | 20.0 |" in out
    with pytest.raises(SystemExit):
        main(["--records", str(tmp_path), "--dataset-label", "other"])


def test_step_series_places_correlations_at_their_steps():
    # Step 10's correlation was undefined (not recorded): without the step series every later
    # entry would shift one step early and a running value would land in the stalled part.
    e = episode(300, 700, -0.3, 0.9, 2.0, 20.0)
    steps = [i for i in range(1000) if i != 10]
    e["portfolio_mu_sigma_corr"] = [e["portfolio_mu_sigma_corr"][i] for i in steps]
    e["portfolio_mu_sigma_corr_step"] = [float(i) for i in steps]
    p = split(e)
    assert len(p["stalled"][0]) == 700 and p["stalled"][0].mean() == pytest.approx(0.9)
    running = p["running"][0]
    assert len(running) == 300 and int(np.isnan(running).sum()) == 1
    assert np.nanmean(running) == pytest.approx(-0.3)
