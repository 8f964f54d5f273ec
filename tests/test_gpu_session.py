"""The GPU session's state: packed into archives a device call can return, unpacked into the next call."""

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
