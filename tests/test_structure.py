"""The shape of the package, read from its source (an AST walk of granflow/; imports inside
functions count as imports):

* no import cycle between files;
* the analysis (granflow/analysis/: what turns measured series into answers) sits below the
  runner: it imports neither granflow.runner nor granflow.cli;
* no branch on a configuration's name outside the scene table (granflow/scenes/) and the NGF
  model (granflow/ngf/): the runner, the plots, the CLI and the spec look a configuration up
  in the table (granflow.scenes.registry) instead of comparing ``config == "chute"``;
* no module outside granflow/dem/ reads a Taichi field of the engine: it goes through the
  engine's read-out (``snapshot()``, ``walls()``, ``wall_displacement()``...);
* no private name (``_name``) is imported from another granflow module or read off an imported
  granflow module: what one module offers another is public and documented.
"""

from __future__ import annotations

import ast
from pathlib import Path

from granflow.scenes.registry import names

PKG = Path(__file__).resolve().parents[1] / "granflow"

#: the engine's Taichi fields (granflow/dem/engine.py, parallel.py): what outside code must
#: not read
ENGINE_FIELDS = {"x", "v", "om", "rad", "kind", "f", "n_free", "w_vel", "w_omega", "w_disp",
                 "w_phi", "w_dR", "w_sv", "w_P", "w_L", "w_gp", "w_load", "w_inertia",
                 "w_force", "w_torque", "w_fsum", "w_tsum", "w_fnsum", "gravity", "hist"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        out[".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts)] = p
    return out


def _import_graph() -> dict[str, set[str]]:
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(p.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                # ``from pkg import submodule`` imports the submodule's file
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod
                           for a in node.names]
            for t in targets:
                if t.startswith("granflow"):
                    r = resolve(t)
                    if r is not None and r != m:
                        graph[m].add(r)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one file (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_files():
    graph = _import_graph()
    assert len(graph) > 50 and graph["granflow.api"]            # the walk found the package
    assert _cycles(graph) == []


def _package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The import graph of the packages (granflow.<package>; the top-level modules alone)."""
    def pkg(m):
        return ".".join(m.split(".")[:2])
    out: dict[str, set[str]] = {}
    for m, targets in graph.items():
        out.setdefault(pkg(m), set()).update(pkg(t) for t in targets if pkg(t) != pkg(m))
    return {k: {t for t in v if t in out} for k, v in out.items()}


def test_no_import_cycle_between_packages():
    """The layering of docs/architecture.md: no package imports one that imports it back."""
    assert _cycles(_package_graph(_import_graph())) == []


def test_the_package_check_finds_a_cycle():
    g = {"granflow.interop.export": {"granflow.runner.sweep"},
         "granflow.runner.runlog": {"granflow.interop.live"},
         "granflow.runner.sweep": set(), "granflow.interop.live": set()}
    assert _cycles(_package_graph(g)) == [["granflow.interop", "granflow.runner"]]


def test_the_cycle_check_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _upward_imports(graph: dict[str, set[str]], package: str,
                    above: tuple[str, ...]) -> list[str]:
    """``module -> target`` for each import of a module of ``package`` into one of ``above``
    (a package or module name and everything below it)."""
    def under(m, p):
        return m == p or m.startswith(p + ".")
    return sorted(f"{m} -> {t}" for m, targets in graph.items() if under(m, package)
                  for t in targets if any(under(t, a) for a in above))


def test_the_analysis_imports_neither_the_runner_nor_the_cli():
    graph = _import_graph()
    assert "granflow.analysis.reduce" in graph and graph["granflow.runner.dem_job"] & {
        m for m in graph if m.startswith("granflow.analysis.")}     # (the walk found both)
    assert _upward_imports(graph, "granflow.analysis", ("granflow.runner", "granflow.cli")) == []


def test_the_upward_import_check_finds_one():
    g = {"granflow.analysis.reduce": {"granflow.runner.sweep", "granflow.scenes"},
         "granflow.analysis.fit": {"granflow.cli"}, "granflow.analysisx": {"granflow.cli"},
         "granflow.runner.sweep": {"granflow.analysis.reduce"}}
    assert _upward_imports(g, "granflow.analysis", ("granflow.runner", "granflow.cli")) == [
        "granflow.analysis.fit -> granflow.cli",
        "granflow.analysis.reduce -> granflow.runner.sweep"]


def _is_name(node, config_names) -> bool:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value in config_names
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return any(_is_name(e, config_names) for e in node.elts)
    return False


def _name_branches(tree, config_names) -> list[int]:
    """Lines that compare something with a configuration's name (==, !=, in, not in; match
    cases), or hold one in a tuple, list or set or as a dict's key or value: a branch on the
    configuration, or a list of them (or a row, a label of one) beside the scene table, which
    a new configuration would miss.  A name in a message or a docstring, or handed to the
    table's lookup (``configuration("planar_shear")``), is not a hit."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and any(
                _is_name(x, config_names) for x in [node.left, *node.comparators]):
            out.append(node.lineno)
        elif isinstance(node, ast.Dict) and any(
                x is not None and _is_name(x, config_names) for x in [*node.keys, *node.values]):
            out.append(node.lineno)
        elif isinstance(node, ast.MatchValue) and _is_name(node.value, config_names):
            out.append(node.lineno)
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)) and _is_name(node, config_names):
            out.append(node.lineno)
    return sorted(set(out))



def test_no_configuration_name_branch_outside_the_scene_table_and_the_ngf_model():
    config_names = set(names())
    assert {"planar_shear", "planar_gravity", "annular", "chute", "inclined"} <= config_names
    found = set()
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG).as_posix()
        if rel.startswith(("scenes/", "ngf/")):
            continue
        src = p.read_text()
        lines = src.splitlines()
        found |= {(f"granflow/{rel}", lines[line - 1].strip())
                  for line in _name_branches(ast.parse(src), config_names)}
    assert found == set()


def test_the_branch_check_finds_a_branch():
    tree = ast.parse('if cfg == "chute":\n    pass\nx = {"annular": 1}\n'
                     'y = c in ("inclined", "planar_shear")\nz = f(config="chute")\n'
                     'w = {"key": "annular"}\nrow = ("chute", 1.0)\nv = ["inclined"]\n'
                     'u = {"planar_shear"}\nmsg = f"{cfg} is not chute"\n'
                     'match cfg:\n    case "annular":\n        pass\n')
    assert _name_branches(tree, {"chute", "annular", "inclined", "planar_shear"}) == [
        1, 3, 4, 6, 7, 8, 9, 12]


def _field_reads(tree) -> list[int]:
    """(Sorted) lines that call ``<engine>.<field>.to_numpy()`` / ``from_numpy`` / ``fill`` or index
    ``<engine>.<field>[None]`` for an engine field: a Taichi field read from outside."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("to_numpy", "from_numpy", "fill"):
            inner = node.value
            if isinstance(inner, ast.Attribute) and inner.attr in ENGINE_FIELDS:
                out.append(node.lineno)
        elif isinstance(node, ast.Subscript) and isinstance(node.value, ast.Attribute) \
                and node.value.attr in ENGINE_FIELDS and isinstance(node.slice, ast.Constant) \
                and node.slice.value is None:
            out.append(node.lineno)
    return sorted(out)


def test_no_module_outside_the_engine_reads_an_engine_field():
    found = []
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG).as_posix()
        if rel.startswith("dem/"):
            continue
        found += [f"granflow/{rel}:{line}" for line in _field_reads(ast.parse(p.read_text()))]
    assert found == []


def test_the_field_check_finds_a_read():
    tree = ast.parse("a = eng.s.w_disp.to_numpy()[1]\nb = eng.s.n_free[None]\nc = eng.snapshot()\n")
    assert _field_reads(tree) == [1, 2]


def _private_uses(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, what) of each ``from granflow... import _x`` and ``mod._x`` on an imported
    granflow module."""
    out, mods = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("granflow"):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    out.append((node.lineno, f"from {node.module} import {a.name}"))
                else:
                    mods.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            mods.update(a.asname or a.name.split(".")[0] for a in node.names
                        if a.name.startswith("granflow"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in mods and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            out.append((node.lineno, f"{node.value.id}.{node.attr}"))
    return out


def test_no_private_name_is_used_across_modules():
    found = [f"{p.relative_to(PKG.parent)}:{line}: {what}" for p in sorted(PKG.rglob("*.py"))
             for line, what in _private_uses(ast.parse(p.read_text()))]
    assert found == [], "\n".join(found)


def test_the_private_name_check_finds_a_use():
    src = ("from granflow.runner.output import _jsonable\n"
           "from granflow.plots import ngf\n"
           "import granflow.units as u\n"
           "x = ngf._save\ny = u._private\nz = ngf.public\n")
    assert [w for _, w in _private_uses(ast.parse(src))] == [
        "from granflow.runner.output import _jsonable", "ngf._save", "u._private"]
