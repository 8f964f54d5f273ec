"""The one method builder: a name and options -> a config -> a SearchMethod, the spec's JSON round trip, and
--method / --method-options on the command line (bad input: one line, exit 2, nothing written)."""

import jax
import numpy as np
import pytest

from mjx_attack import run
from mjx_attack.search import (METHODS, DEConfig, DERaceConfig, EvosaxConfig, FDConfig, RandomSearchConfig,
                               build_method, config_from_json, config_name, config_to_json, make_method,
                               method_config, method_options)
from mjx_attack.spec import attack_spec, from_json


@pytest.mark.parametrize("name,config_class,batch", [
    ("random", RandomSearchConfig, 16), ("de", DEConfig, 16), ("fd", FDConfig, 4), ("de-race", DERaceConfig, 16),
    ("evosax:CMA_ES", EvosaxConfig, 8), ("evosax:PSO", EvosaxConfig, 8)])
def test_a_name_builds_its_config_and_method(name, config_class, batch):
  config = method_config(name, 0.5, 8)
  assert type(config) is config_class and config_name(config) == name
  assert config_from_json(config_to_json(config)) == config
  method = build_method(config, 3)
  assert method.name == name and method.batch_size == batch and method.dimension == 3
  assert make_method(name, 3, 0.5, population_size=8).batch_size == batch
  state = method.init(jax.random.PRNGKey(0))
  candidates, _ = method.ask(jax.random.PRNGKey(1), state)
  assert candidates.shape == (batch, 3) and float(np.max(np.abs(candidates))) <= 0.5


def test_options_set_the_constants_and_unknown_ones_are_named():
  assert method_config("de", 0.5, 8, {"crossover_rate": 0.9}).crossover_rate == 0.9
  race = method_config("de-race", 0.5, 8, {"error_rate": 0.01, "stages": (0.2, 1.0), "tiers": (0.5, 1.0)})
  assert race.error_rate == 0.01 and race.stages == (0.2, 1.0)
  assert "error_rate" in method_options("de-race") and "std_init" in method_options("evosax:SNES")
  assert set(METHODS) == {"random", "de", "fd", "de-race"}
  with pytest.raises(ValueError, match=r"method options: 'step' not among de's options \(crossover_rate, "):
    method_config("de", 0.5, 8, {"step": 0.1})
  with pytest.raises(ValueError, match="unknown method 'cma'; choose one of random, de, fd, de-race or evosax"):
    method_config("cma", 0.5, 8)


@pytest.mark.parametrize("method,options", [("evosax:SNES", {"std_init": 0.4}), ("de-race", {"error_rate": 0.02})])
def test_a_spec_with_a_new_method_round_trips_through_json(method, options):
  spec = attack_spec("ant", method=method, preset="cpu", search=options)
  assert spec.method == method
  data = spec.to_json()
  assert data["search"]["method"] == method
  assert from_json(data) == spec
  assert spec.search_identity()["search"] == data["search"]


@pytest.mark.parametrize("argv,message", [
    (["--method", "evosax:CMA_ES", "--method-options", '{"std_int": 1}'],
     "--method-options for evosax:CMA_ES: 'std_int' unknown; its options: "),
    (["--method", "evosax:CMA_ES", "--method-options", "[1, 2]"], "--method-options must be a JSON object"),
    (["--method", "evosax:CMA_ES", "--method-options", "{std_init: 1}"], "--method-options is not JSON"),
    (["--method", "de", "--cr", "0.5", "--method-options", '{"crossover_rate": 0.6}'],
     "--method-options sets crossover_rate, which a flag sets too"),
    (["--method", "de-race", "--method-options", '{"error_rate": 2}'], r"de-race error_rate α must be in \(0, 1\)"),
    (["--method", "evosax:Nope"], "unknown evosax strategy 'Nope'"),
    (["--method", "evosax:CMA_ES", "--cr", "0.5"], "--cr applies to --method de or de-race only"),
])
def test_bad_method_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
  out = tmp_path / "run"
  assert run.main([*argv, "--out", str(out), "--cache-dir", "off"]) == 2
  error = capsys.readouterr().err
  assert error.count("\n") == 1 and error.startswith("error: ")
  assert __import__("re").search(message, error), error
  assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("method,options", [("de-race", '{"error_rate": 0.1}'), ("evosax:SNES", '{"std_init": 0.5}')])
def test_the_cli_attacks_with_a_new_method_and_resumes_it(method, options, tmp_path, capsys):
  import json

  out = tmp_path / "run"
  sizes = ["--preset", "cpu", "--population", "4", "--rollouts", "4", "--horizon", "20", "--rescore-rollouts", "4",
           "--chunk", "1", "--cache-dir", "off", "--out", str(out), "--method", method, "--method-options", options]
  assert run.main([*sizes, "--generations", "1"]) == 0
  assert run.main([*sizes, "--generations", "2", "--resume"]) == 0  # extends the checkpointed search
  result = json.loads((out / "result.json").read_text())
  assert result["spec"]["search"]["method"] == method and len(result["history"]["generation"]) == 2
  key = "error_rate" if method == "de-race" else "options"
  assert result["spec"]["search"][key] == json.loads(options).get(key, json.loads(options))
  assert np.isfinite(result["fitness"]["search_best"])
