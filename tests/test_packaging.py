"""The package as a user installs it: the packages and data a wheel holds, the console scripts, outputs under runs/,
and (slow) a built wheel in a fresh environment attacking the shipped Ant from another folder."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest
import setuptools

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
POLICIES_PACKAGE = "mjx_attack._policies"


def test_the_package_list_names_every_package_and_the_shipped_policies():
  listed = PYPROJECT["tool"]["setuptools"]["packages"]
  found = setuptools.find_packages(str(ROOT), include=["mjx_attack", "mjx_attack.*"])
  assert sorted(listed) == sorted([*found, POLICIES_PACKAGE])
  assert PYPROJECT["tool"]["setuptools"]["package-dir"][POLICIES_PACKAGE] == "policies"


def test_every_console_script_is_a_callable_main():
  scripts = PYPROJECT["project"]["scripts"]
  for command in ("mjx-attack", "mjx-attack-audit", "mjx-attack-harden", "mjx-attack-reproduce", "mjx-attack-train",
                  "mjx-attack-quality"):
    module, _, function = scripts[command].partition(":")
    assert callable(getattr(importlib.import_module(module), function)), command


def test_reproduce_and_train_write_under_runs_by_default():
  from mjx_attack.reproduce.__main__ import DEFAULT_OUT as reproduce_out
  from mjx_attack.train.cli import DEFAULT_OUT as train_out

  assert reproduce_out.parts[0] == "runs" and train_out.parts[0] == "runs"


def _shipped_files() -> set[str]:
  """Every file of a shipped policy, relative to policies/: the Brax victims' seed folders and the SB3 victims'
  folders (candidates/ is not shipped)."""
  files = [*(ROOT / "policies").glob("*/seed*/**/*"), *(ROOT / "policies").glob("sb3-*/*")]
  return {str(p.relative_to(ROOT / "policies")) for p in files if p.is_file() and "__pycache__" not in p.parts}


def test_the_gymnasium_robots_victims_are_shipped_files():
  from mjx_attack.external_policies import SHIPPED_GYMNASIUM

  shipped = _shipped_files()
  for env, model in SHIPPED_GYMNASIUM.items():
    folder = Path(model).parent
    assert {str(folder / name) for name in ("model.zip", "training.json", "quality.json")} <= shipped, env


def _build_wheel(tmp_path: Path) -> Path:
  """A wheel of the package built from a copy of its sources (the checkout gets no build/ folder)."""
  source = tmp_path / "source"
  source.mkdir()
  for name in ("pyproject.toml", "README.md"):
    shutil.copy2(ROOT / name, source / name)
  ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
  shutil.copytree(ROOT / "mjx_attack", source / "mjx_attack", ignore=ignore)
  shutil.copytree(ROOT / "policies", source / "policies", ignore=ignore)
  subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                  "-w", str(tmp_path / "dist"), str(source)], check=True, capture_output=True, text=True)
  (wheel,) = (tmp_path / "dist").glob("mjx_attack-*.whl")
  return wheel


def _fresh_environment(tmp_path: Path, wheel: Path) -> Path:
  """A new virtual environment with the wheel installed and this environment's dependencies on its path (no
  download; this environment's editable mjx_attack, if any, stays out: a path line runs no .pth of its folder)."""
  venv = tmp_path / "venv"
  subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
  python = venv / "bin" / "python"
  site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip())
  deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
  (site / "mjx_attack_test_dependencies.pth").write_text("\n".join(sorted(deps)) + "\n")
  subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                 check=True, capture_output=True, text=True)
  return venv


@pytest.mark.slow
def test_a_wheel_installed_elsewhere_attacks_the_shipped_ant(tmp_path):
  wheel = _build_wheel(tmp_path)
  with zipfile.ZipFile(wheel) as archive:
    names = archive.namelist()
  prefix = "mjx_attack/_policies/"
  shipped = {name[len(prefix):] for name in names if name.startswith(prefix)}
  assert shipped - {"README.md"} == _shipped_files()
  assert not any(name.startswith(prefix + "candidates/") for name in names)

  venv = _fresh_environment(tmp_path, wheel)
  elsewhere = tmp_path / "elsewhere"
  elsewhere.mkdir()
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "MJX_ATTACK_CACHE": "off"}
  env.pop("PYTHONPATH", None)
  env.pop("MJX_ATTACK_COMMIT", None)
  where = subprocess.run([str(venv / "bin" / "python"), "-c", "import mjx_attack; print(mjx_attack.__file__)"],
                         cwd=elsewhere, env=env, check=True, capture_output=True, text=True).stdout
  assert Path(where).resolve().is_relative_to(venv.resolve())
  run = subprocess.run([str(venv / "bin" / "mjx-attack"), "--population", "4", "--rollouts", "2", "--horizon", "10",
                        "--generations", "1", "--chunk", "1", "--rescore-rollouts", "4", "--out", "attack"],
                       cwd=elsewhere, env=env, capture_output=True, text=True, timeout=900)
  assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
  result = json.loads((elsewhere / "attack" / "result.json").read_text())
  assert result["status"] == "complete"
  assert Path(result["policy"]["path"]).resolve().is_relative_to(venv.resolve())  # the installed copy of ant/seed0
  assert result["policy"]["metadata"]["env"] == "ant"
  assert result["commit"] == "unknown"  # an installed package names no commit of a repository around it
