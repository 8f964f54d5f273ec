"""The GPU session: its state packed into archives a device call can return and unpacked into the next call,
and its plans' training commands accepted by `train` before a GPU call is spent on them."""

from pathlib import Path

import pytest

from benchmarks import gpu_session


def test_state_packs_candidates_apart_and_unpacks_to_the_same_tree(tmp_path):
  state = tmp_path / "state"
  files = {"done.json": "{}", "logs/ant-seeds-0.log": "step 0", "ant-seed0/metadata.json": "{}",
           "cand-ant-seed0/000001/d": "x" * 100, "cand-ant-seed1/000002/d": "y", "bench/engine.json": "[]"}
  for name, text in files.items():
    (state / name).parent.mkdir(parents=True, exist_ok=True)
    (state / name).write_text(text)

  archives = gpu_session.pack_state(state, tmp_path / "out")
  assert sorted(a.name for a in archives) == ["cand-ant-seed0.tgz", "cand-ant-seed1.tgz", "state.tgz"]
  gpu_session.unpack_state(tmp_path / "out", tmp_path / "next")
  unpacked = {str(p.relative_to(tmp_path / "next")): p.read_text()
              for p in (tmp_path / "next").rglob("*") if p.is_file()}
  assert unpacked == files


def test_more_candidate_folders_than_archives_stay_in_state_and_no_archives_are_refused(tmp_path):
  for i in range(gpu_session.MAX_ARCHIVES + 2):
    (tmp_path / "state" / f"cand-{i}").mkdir(parents=True)
    (tmp_path / "state" / f"cand-{i}" / "d").write_text(str(i))
  archives = gpu_session.pack_state(tmp_path / "state", tmp_path / "out")
  assert len(archives) == gpu_session.MAX_ARCHIVES and archives[-1].name == "state.tgz"
  gpu_session.unpack_state(tmp_path / "out", tmp_path / "next")
  assert sorted(p.name for p in (tmp_path / "next").iterdir()) == sorted(p.name for p in (tmp_path / "state").iterdir())
  (tmp_path / "empty").mkdir()
  with pytest.raises(FileNotFoundError, match="no \\*.tgz state archives"):
    gpu_session.unpack_state(tmp_path / "empty", tmp_path / "next")


def test_every_planned_training_parses_into_a_recipe(tmp_path, monkeypatch):
  """A typo in a plan would cost a GPU call: each `mjx_attack.train` command of every plan parses and builds
  its recipe (nothing is trained)."""
  from mjx_attack import train

  monkeypatch.chdir(Path(__file__).resolve().parents[1])  # plans name repository paths (--init-from)
  checked = 0
  for plan, stages in gpu_session.PLANS.items():
    for stage in stages:
      for command in stage.commands:
        if command[1:3] != ("-m", "mjx_attack.train"):
          continue
        argv = [arg.replace("{state}", str(tmp_path)) for arg in command[3:]]
        parser = train.build_parser()
        try:
          recipe = train.recipe_from_args(parser.parse_args(argv), parser)
        except SystemExit:
          pytest.fail(f"plan {plan!r}, stage {stage.name!r}: train rejects {' '.join(argv)}")
        assert recipe.env in ("ant", "humanoid"), (plan, stage.name)
        checked += 1
  assert checked >= 10
  seed1 = gpu_session.PLANS["session15"][0].commands[0]
  parser = train.build_parser()
  assert train.recipe_from_args(parser.parse_args(seed1[3:]), parser).ppo.num_evals == 9
