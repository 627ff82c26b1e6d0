"""The W3 sweep: a heavier torque-rate weight buys torque change with accuracy."""

import csv

import pytest

from mybot.experiments.weight_sweep import sweep_torque_rate_weight, write_sweep


def test_heavier_torque_rate_weight_trades_accuracy_for_smoothness(
    model, paper_reference, tmp_path
):
    points = sweep_torque_rate_weight(model, paper_reference, scales=(1.0, 10.0), progress=False)
    light, heavy = points
    assert heavy.torque_change_reduction_pct > light.torque_change_reduction_pct > 0
    assert heavy.metrics.final_position_error > light.metrics.final_position_error
    assert heavy.metrics.path_length < light.metrics.path_length
    write_sweep(points, tmp_path)
    with (tmp_path / "sweep.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [float(r["w3_scale"]) for r in rows] == [1.0, 10.0]
    assert float(rows[0]["final_position_error_m"]) == pytest.approx(
        light.metrics.final_position_error
    )
    assert (tmp_path / "sweep.png").stat().st_size > 10_000


def test_scales_must_be_positive(model, paper_reference):
    with pytest.raises(ValueError, match="positive"):
        sweep_torque_rate_weight(model, paper_reference, scales=(0.0,), progress=False)
