"""The import graph: no cycles among the package's modules, the search package knows no robot, and the
robots' records and the presets sit below every workflow that reads them."""

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mjx_attack"
WORKFLOWS = ("mjx_attack.spec", "mjx_attack.job", "mjx_attack.run", "mjx_attack.audit", "mjx_attack.harden",
             "mjx_attack.reproduce", "mjx_attack.train")


def _module_name(path: Path) -> str:
  parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
  return {_module_name(path): path for path in PACKAGE.rglob("*.py")}


def _top_level_imports(path: Path, modules: dict[str, Path]) -> set[str]:
  """The package modules ``path`` imports when it is imported: every import outside a function or class body
  (those inside one run when it is called, as the package's lazy imports do). The packages above ``path`` are
  left out: they are being imported already when it is."""
  name = _module_name(path)
  package = name if path.name == "__init__.py" else name.rpartition(".")[0]
  found = set()

  def visit(nodes):
    for node in nodes:
      if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        continue
      if isinstance(node, ast.Import):
        found.update(alias.name for alias in node.names)
      elif isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
          base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
        for alias in node.names:  # a submodule by name, else a name of the module
          found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base)
      for field in ("body", "orelse", "finalbody", "handlers"):
        visit(getattr(node, field, []) or [])

  visit(ast.parse(path.read_text()).body)
  return {module for module in found if module in modules and module != name and not name.startswith(module + ".")}


def _graph() -> dict[str, set[str]]:
  modules = _modules()
  return {name: _top_level_imports(path, modules) for name, path in modules.items()}


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
  seen, stack = set(), [start]
  while stack:
    for module in graph[stack.pop()]:
      if module not in seen:
        seen.add(module)
        stack.append(module)
  return seen


def test_the_module_imports_have_no_cycle():
  graph = _graph()
  state: dict[str, str] = {}

  def walk(module: str, path: list[str]) -> list[str] | None:
    state[module] = "open"
    for imported in sorted(graph[module]):
      if state.get(imported) == "open":
        return path + [module, imported]
      if imported not in state:
        cycle = walk(imported, path + [module])
        if cycle:
          return cycle
    state[module] = "done"
    return None

  for module in sorted(graph):
    if module not in state:
      cycle = walk(module, [])
      assert cycle is None, "import cycle: " + " -> ".join(cycle[cycle.index(cycle[-1]):])


def test_the_records_and_presets_import_no_workflow():
  graph = _graph()
  for module in ("mjx_attack.robots", "mjx_attack.presets"):
    above = sorted(m for m in _closure(graph, module) if m.startswith(WORKFLOWS))
    assert not above, f"{module} imports the workflows {above}"


def test_the_search_package_imports_no_robot_and_names_none():
  from mjx_attack.envs import ENV_NAMES

  graph = _graph()
  search = [name for name in graph if name.startswith("mjx_attack.search")]
  outside = sorted({m for name in search for m in _closure(graph, name)
                    if not m.startswith("mjx_attack.search") and m != "mjx_attack"})
  assert not [m for m in outside if m.startswith(("mjx_attack.envs", "mjx_attack.robots", "mjx_attack.policies"))], \
      outside
  robot_name = re.compile(r"\b(" + "|".join(map(re.escape, ENV_NAMES)) + r")\b", re.IGNORECASE)
  for name in search:
    source = _modules()[name].read_text()
    assert not robot_name.search(source), f"{name} names the robot {robot_name.search(source).group()!r}"



def test_the_experiment_layer_imports_no_workflow_and_the_workflows_are_siblings():
  """The experiment units import none of the workflows that compose them; reproduce, audit and harden import
  none of each other, and the hardening's attack is the experiments' sweep search."""
  graph = _graph()
  workflows = ("mjx_attack.reproduce", "mjx_attack.audit", "mjx_attack.harden")
  layer = [name for name in graph if name.startswith("mjx_attack.experiments")]
  above = sorted({m for name in layer for m in _closure(graph, name) if m.startswith(workflows)})
  assert not above, f"the experiment layer imports the workflows {above}"
  for workflow in workflows:
    own = [name for name in graph if name.startswith(workflow)]
    others = tuple(w for w in workflows if w != workflow)
    siblings = sorted({m for name in own for m in _closure(graph, name) if m.startswith(others)})
    assert not siblings, f"{workflow} imports {siblings}"
  assert "mjx_attack.experiments.searches" in graph["mjx_attack.harden.attacks"]
