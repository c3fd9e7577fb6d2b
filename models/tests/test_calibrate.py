"""Temperature scaling: on an overconfident synthetic head it recovers the temperature (checked
against a brute-force grid over T), lowers NLL and ECE; the CLI writes model.json."""

import json
import shutil

import numpy as np
import pytest

from tt.calibrate import CalibrationError, calibrate_head, ece, fit_temperature, main, nll


def overconfident(n=4000, classes=11, scale=3.0, seed=0):
    rng = np.random.default_rng(seed)
    true = rng.standard_normal((n, classes)) * 1.5
    p = np.exp(true) / np.exp(true).sum(1, keepdims=True)
    labels = np.array([rng.choice(classes, p=row) for row in p])
    return true * scale, labels  # logits 3x too sharp


def test_recovers_temperature_and_lowers_nll_and_ece():
    logits, labels = overconfident()
    t = fit_temperature(logits, labels)
    grid = np.exp(np.linspace(np.log(0.05), np.log(20), 4001))
    best = grid[np.argmin([nll(logits, labels, g) for g in grid])]
    assert t == pytest.approx(best, rel=2e-3)
    assert t == pytest.approx(3.0, rel=0.1)
    r = calibrate_head(logits, labels)
    assert r["nll_after"] < r["nll_before"] - 0.1
    assert r["ece_after"] < r["ece_before"] / 2


def test_calibrated_head_stays_near_one():
    logits, labels = overconfident(scale=1.0, seed=1)
    assert fit_temperature(logits, labels) == pytest.approx(1.0, abs=0.1)
    assert ece(logits, labels) < 0.05


def test_bad_input():
    with pytest.raises(CalibrationError):
        fit_temperature(np.zeros((3, 4)), np.zeros(2, int))


def test_cli_writes_temperatures(trained, synthetic_dataset, tmp_path):
    shutil.copytree(trained[1], tmp_path, dirs_exist_ok=True)
    assert main(["--model", str(tmp_path), "--dataset", str(synthetic_dataset)]) == 0
    meta = json.loads((tmp_path / "model.json").read_text())
    report = json.loads((tmp_path / "calibration.json").read_text())
    for head in ("reward", "value"):
        assert meta["temperature"][head] == report[head]["temperature"] > 0
        assert report[head]["nll_after"] <= report[head]["nll_before"] + 1e-12
        assert report[head]["n"] > 0
