"""The robots' records and the preset table: what they hold against the envs and the committed results."""

import dataclasses
import json
from pathlib import Path

import pytest

from mjx_attack.envs import make_env
from mjx_attack.presets import PRESETS, audit_scale, harden_sizes, reproduction_scale
from mjx_attack.robots import PAPER_POPULATION_PER_ACTUATOR, ROBOTS, paper_population, robot, robot_names

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "reproduction"


@pytest.mark.parametrize("env_name", robot_names("paper"))
def test_the_papers_population_is_15_per_actuator_of_the_env(env_name):
  paper = robot(env_name).paper
  assert make_env(env_name, impl="jax").action_size == paper.actuators
  assert paper.population == PAPER_POPULATION_PER_ACTUATOR * paper.actuators == paper_population(env_name)


def test_a_robot_without_a_record_is_refused_naming_those_with_one():
  with pytest.raises(ValueError, match="no record of robot 'reacher'; there is one for ant, humanoid, hopper"):
    robot("reacher")
  with pytest.raises(ValueError, match="no optional field"):
    robot_names("victim")
  assert paper_population("reacher") == PAPER_POPULATION_PER_ACTUATOR * make_env("reacher").action_size


def test_every_record_names_its_shipped_victim_and_the_workflows_read_the_same_records():
  assert robot_names("reproduction") == robot_names("harden") == robot_names("paper") == ("ant", "humanoid")
  assert set(robot_names("training")) == set(robot_names("mujoco_c_reference")) == set(ROBOTS)
  policies = Path(__file__).resolve().parents[1] / "policies"
  for name, record in ROBOTS.items():
    assert (policies / record.victim / "seed0" / "metadata.json").is_file(), name


def test_each_presets_sizes_follow_from_the_table_and_the_records():
  paper = PRESETS["paper"]
  for env_name in robot_names("reproduction"):
    np_ = paper_population(env_name)
    budget = robot(env_name).reproduction["paper"]
    scale = reproduction_scale("paper", env_name)
    assert (scale.population, scale.rollouts, scale.horizon, scale.sweep_max_generations) == (
        np_, 100, 1000, budget.sweep_generations)
    assert scale.compare_env_steps == budget.compare_generations * scale.generation_env_steps
    harden = harden_sizes("paper", env_name)
    assert harden.evaluation == dataclasses.replace(paper.attack, population=np_, chunk=1)
    assert (harden.round_attack.population, harden.round_attack.horizon) == (np_, paper.attack.horizon)
  # the audit runs the Ant reproduction's budgets at any robot's NP
  hopper, ant = audit_scale("paper", "hopper", search_seed=4), reproduction_scale("paper", "ant")
  assert (hopper.population, hopper.search_seeds, hopper.policy_seeds) == (paper_population("hopper"), (4,), (0,))
  assert (hopper.sweep_max_generations, hopper.compare_env_steps // hopper.generation_env_steps) == (
      ant.sweep_max_generations, ant.compare_env_steps // ant.generation_env_steps)
  assert audit_scale("cpu", "ant").compare_env_steps == 1  # the audit compares no methods
  assert reproduction_scale("cpu", "humanoid").horizon == robot("humanoid").reproduction["cpu"].horizon == 10
  with pytest.raises(ValueError, match="unknown audit scale 'gpu'"):
    audit_scale("gpu", "ant")
  with pytest.raises(ValueError, match="no reproduction budget"):
    reproduction_scale("paper", "hopper")


@pytest.mark.committed_data
@pytest.mark.parametrize("env_name", robot_names("reproduction"))
def test_the_committed_reproduction_ran_at_the_paper_presets_sizes(env_name):
  """The committed reproduction's units are keyed by their sizes: the preset must still give them (its policy
  seeds were chosen on the command line)."""
  committed = json.loads((RESULTS / f"{env_name}.json").read_text())
  scale = dataclasses.replace(reproduction_scale("paper", env_name),
                              policy_seeds=tuple(committed["scale"]["policy_seeds"]))
  assert json.loads(json.dumps(dataclasses.asdict(scale))) == committed["scale"]
  from mjx_attack.reproduce.scale import PAPER

  assert PAPER[env_name] == committed["paper"]
