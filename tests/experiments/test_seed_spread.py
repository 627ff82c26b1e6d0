"""The seed-spread study: its statistics against plain numpy on made-up scores, its recipes of
one seed each, and its one-line error for bad seeds."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from mybot.agents.learning.recipe import load_recipe, parse_recipe
from mybot.experiments.studies.seed_spread import (
    STATISTICS,
    interval_estimates,
    iqm,
    main,
    parse_seeds,
    seed_recipe,
    stratified_resamples,
    table,
)

TINY = Path(__file__).resolve().parents[2] / "experiments" / "recipes" / "tiny.yml"


def test_the_iqm_is_the_mean_of_the_middle_half_of_all_entries():
    assert iqm(np.arange(1.0, 9.0).reshape(1, 2, 4))[0] == pytest.approx(4.5)  # 3, 4, 5, 6
    scores = np.random.default_rng(1).standard_cauchy((3, 5))
    middle = np.sort(scores.ravel())[3:12]  # 15 entries: a quarter (3) cut at either end
    assert iqm(scores[None])[0] == pytest.approx(middle.mean(), rel=1e-12)
    assert interval_estimates(scores, reps=10)["iqm"]["estimate"] == pytest.approx(middle.mean())
    assert interval_estimates(scores, reps=10)["mean"]["estimate"] == pytest.approx(scores.mean())


def test_each_interval_holds_its_estimate():
    scores = np.random.default_rng(2).gamma(2.0, size=(3, 40))
    for name, entry in interval_estimates(scores, reps=2000).items():
        assert entry["low"] < entry["estimate"] < entry["high"], name


def test_a_resample_draws_each_reach_from_its_own_seeds():
    scores = np.arange(12.0).reshape(3, 4)  # every entry distinct
    resampled = stratified_resamples(scores, 500, np.random.default_rng(3))
    assert resampled.shape == (500, 3, 4)
    for reach in range(4):
        assert np.isin(resampled[:, :, reach], scores[:, reach]).all()
    assert len(np.unique(resampled[:, :, 0])) == 3  # and from all of them


def test_seeds_that_agree_on_every_reach_leave_no_spread_however_far_the_reaches_differ():
    """The strata are the reaches: only the seeds are resampled."""
    scores = np.tile(np.array([-50.0, 3.0, 40.0, 100.0, 7.0]), (3, 1))
    for name, entry in interval_estimates(scores, reps=500).items():
        assert entry["low"] == pytest.approx(entry["high"]), name
        assert entry["estimate"] == pytest.approx(entry["low"]), name


def test_the_bootstrap_of_the_mean_is_the_enumerated_distribution_of_two_seeds_on_two_reaches():
    """Each of the 4 entries takes one of its reach's 2 values: 16 equally likely samples."""
    scores = np.array([[1.0, 10.0], [4.0, 30.0]])
    choices = itertools.product(*[scores[:, reach] for reach in (0, 0, 1, 1)])
    exact = np.array([np.mean(sample) for sample in choices])
    reps = 20_000
    estimated = interval_estimates(scores, reps=reps, confidence=0.95)["mean"]
    # the 2.5 % and 97.5 % quantiles of 16 atoms of 6.25 % each: the least and the greatest
    assert estimated["low"] == pytest.approx(exact.min())
    assert estimated["high"] == pytest.approx(exact.max())
    samples = STATISTICS["mean"](stratified_resamples(scores, reps, np.random.default_rng(4)))
    assert set(np.round(samples, 9)) <= set(np.round(exact, 9))
    assert samples.mean() == pytest.approx(exact.mean(), abs=5 * exact.std() / np.sqrt(reps))


def test_the_table_has_a_row_per_split_and_one_per_seed():
    scores = np.random.default_rng(5).normal(50.0, 10.0, size=(2, 6))
    entry = {"reaches": 6}
    for metric in ("normalized_score", "ratio"):
        entry[metric] = interval_estimates(scores, reps=100)
        entry[metric]["per_seed_mean"] = scores.mean(axis=1).tolist()
    record = {
        "seeds": [4, 9],
        "bootstrap": {"confidence": 0.95},
        "summary": {"validation": entry, "test": entry},
    }
    rows = [
        line for line in table(record).splitlines() if line.startswith("| ") and "---" not in line
    ]
    assert [row.split(" | ")[0] for row in rows] == [
        "| split", "| validation", "| test", "| training seed", "| 4", "| 9",
    ]  # fmt: skip
    assert f"{scores.mean():.1f} [" in rows[1]


def test_a_seed_recipe_is_the_recipe_with_its_seed_replaced():
    text = seed_recipe(TINY.read_text(), TINY.name, 7)
    assert parse_recipe(yaml.safe_load(text)) == replace(load_recipe(TINY), seed=7)


@pytest.mark.parametrize("seeds", ["0,0", "3", "a,b", "-1,2", "", "0,,1"])
def test_bad_seeds_are_one_line_and_status_2_before_any_work(seeds, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["--recipe", str(TINY), f"--seeds={seeds}", "--out", str(out)])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (
        "seed_spread: error: --seeds must be two or more distinct integers >= 0 separated by "
        f"commas (e.g. 0,1,2), got {seeds!r}"
    )
    assert not out.exists()


def test_parse_seeds_keeps_their_order():
    assert parse_seeds("2,0,5") == [2, 0, 5]
