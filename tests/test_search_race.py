"""The search race's headline: the deepest target a contestant on the engine's evaluator reaches, and its ratios
to the best evosax strategy at its defaults and to scipy (bounded from below when they never get there)."""

import pytest

from benchmarks import search_race, search_race_report


def _part(label, points):
  return {"label": label, "curve": [{"seconds": t, "search_seconds": t, "generation": i, "evaluations": i,
                                     "held_out_return": r} for i, (t, r) in enumerate(points)]}


def test_headline_is_the_deepest_target_reached_with_its_ratios():
  parts = {"engine": _part("DE", [(10.0, 48.0), (30.0, 39.0), (60.0, 34.0)]),
           "de_race": _part("race", [(8.0, 45.0), (20.0, 34.0), (50.0, 31.0)]),
           "evosax_CMA_ES": _part("CMA", [(9.0, 49.0), (40.0, 34.5)]),
           "de_race_warm": _part("race warm", [(2.0, 29.0)]),  # warm runs do not make the headline
           "scipy": _part("scipy", [(100.0, 49.0), (900.0, 41.0)])}
  top = search_race_report.headline(parts, 100.0)
  assert top["fraction"] == 0.35 and top["best"] == "de_race" and top["seconds"] == 20.0
  assert top["evosax_defaults"] == {"seconds": 40.0, "ratio": 2.0, "bound": False}
  assert top["scipy"] == {"seconds": 900.0, "ratio": 45.0, "bound": True}
  line = search_race_report.headline_line(top)
  assert line.startswith("Headline: the deepest target reached is ≤ 35 % of the unattacked return; race first, 20 s")
  assert "2× sooner than the best evosax strategy at its defaults (40 s)" in line
  assert "≥ 45× sooner than scipy DE (not reached in 900 s)" in line
  rows = search_race_report.target_rows(parts, 100.0)
  assert rows[0] == ["DE", "10", "30", "60", "> 60"] and rows[-1] == ["scipy", "100", "> 900", "> 900", "> 900"]
  assert search_race_report.headline({"scipy": parts["scipy"]}, 100.0) == {"fraction": None}


def test_contestants_are_the_engine_methods_evosax_strategies_and_the_baselines():
  assert search_race.engine_contestant("de_race") == ("de-race", {}, False)
  assert search_race.engine_contestant("evosax_SNES_warm") == ("evosax:SNES", {}, False)
  assert search_race.engine_contestant("evosax")[0] == "evosax:DifferentialEvolution"
  assert search_race.contestant_names("one_core,scipy,engine,evosax_xNES") == ["engine", "scipy", "one_core",
                                                                               "evosax_xNES"]
  with pytest.raises(ValueError, match="unknown contestant 'cmaes'"):
    search_race.contestant_names("engine,cmaes")
