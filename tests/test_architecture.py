"""The engine's layering, read from its source: what may import what.

- ``engine/`` never imports bpy, Blender's other modules or the add-on (it runs outside Blender);
- ``engine.core``, ``engine.geo``, ``engine.lod2`` and ``engine.errors`` never import torch, directly or
  through what they import (the add-on's City Block and meshing, and the CLI's geo commands, need no torch);
- the engine's import graph has no cycles;
- the add-on's installer installs what ``requirements.txt`` lists.

The graph is built with ``ast`` from every ``import`` statement in engine/*.py, at module level and inside
functions alike (a lazy import is still an import), relative imports resolved. Importing ``a.b.c`` also runs
``a/__init__`` and ``a/b/__init__``, and ``importlib.import_module`` of a name that the module spells out as a
string (the CLI's command table) is an import too. Failures name the import chain, each step with its line.
"""
import ast
import subprocess
import sys
from pathlib import Path

from helpers import REPO

ENGINE = REPO / "engine"
BLENDER_MODULES = {"bpy", "bmesh", "mathutils", "bpy_extras", "gpu", "gpu_extras", "bl_math", "blf", "aud",
                   "freestyle", "idprop", "imbuf", "bl_ui", "bl_operators", "addon_utils"}
ADDON = "aim2pc_addon"
TORCH_FREE = ("engine.core", "engine.geo", "engine.lod2", "engine.errors", "engine.heights.rule", "engine.heights.sun",
              "engine.heights.shadows", "engine.heights.lean")


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(ENGINE.rglob("*.py"))}


def package_of(name: str) -> str:
    return name if MODULES[name].name == "__init__.py" else name.rpartition(".")[0]


def parents(name: str) -> list[str]:
    """The packages whose ``__init__`` runs before ``name`` (outermost first)."""
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def resolve(importer: str, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` names ("<outside engine>..." where dots climb out of it)."""
    if node.level == 0:
        return node.module
    base = package_of(importer).split(".")
    if node.level - 1 >= len(base):
        return f"<outside engine>.{node.module or ''}".rstrip(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(name: str) -> list[tuple[str, int]]:
    """(imported module, line) for every import in the module: engine modules by full name, others as written."""
    tree = ast.parse(MODULES[name].read_text(), str(MODULES[name]))
    dynamic = any(isinstance(node, ast.Attribute) and node.attr == "import_module" for node in ast.walk(tree))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            module = resolve(name, node)
            if module != name:  # a package's ``from . import x`` runs no other module than x
                found.append((module, node.lineno))
            # ``from package import name`` imports the submodule ``package.name`` where there is one.
            found += [(f"{module}.{alias.name}", node.lineno) for alias in node.names
                      if f"{module}.{alias.name}" in MODULES]
        elif dynamic and isinstance(node, ast.Constant) and node.value in MODULES:
            found.append((node.value, node.lineno))
    return found


def import_graph() -> dict[str, list[tuple[str, int]]]:
    """Module -> what importing it imports next: its own imports, and each engine import's parent packages."""
    graph = {}
    for name in MODULES:
        edges = []
        for module, line in imports_of(name):
            if module in MODULES:
                edges += [(parent, line) for parent in parents(module) if parent != name]
            edges.append((module, line))
        graph[name] = list(dict.fromkeys(edges))
    return graph


GRAPH = import_graph()


def chain_to(start: str, is_target) -> list[str] | None:
    """The shortest import chain from importing ``start`` (its parent packages included) to a module that
    ``is_target``, as "module (line N)" steps; None when there is none."""
    first = [(parent, f"{parent} (run first: package of {start})") for parent in parents(start)] + [(start, start)]
    seen = {module for module, _ in first}
    queue = [(module, [step]) for module, step in first]
    while queue:
        module, chain = queue.pop(0)
        if is_target(module):
            return chain
        for imported, line in GRAPH.get(module, ()):
            if imported not in seen:
                seen.add(imported)
                queue.append((imported, chain + [f"{imported} (line {line} of {module})"]))
    return None


def top_level(module: str) -> str:
    return module.split(".")[0]


def test_the_graph_sees_lazy_relative_and_package_imports():
    """The graph's reading of today's code, so that the checks below cannot pass by seeing nothing."""
    prior = dict(GRAPH["engine.roof.prior"])
    assert "engine.nets.camera_fit" in prior, "roof.prior's lazy import of nets.camera_fit (inside a method)"
    assert "engine.nets" in prior, "importing nets.camera_fit runs nets/__init__ first"
    assert "engine.core.frame" in dict(GRAPH["engine.heights.rule"])
    assert chain_to("engine.roof.prior", lambda module: top_level(module) == "torch"), "roof.prior reaches torch"
    assert "engine.cli.batch" in dict(GRAPH["engine.cli"]), "the CLI's command table (from . import batch, ...)"


def test_engine_never_imports_blender_or_the_addon():
    offenders = []
    for name in MODULES:
        for module, line in imports_of(name):
            if top_level(module) in BLENDER_MODULES | {ADDON} or module.startswith("<outside engine>"):
                offenders.append(f"{name} imports {module} (line {line} of {MODULES[name].relative_to(REPO)})")
    assert not offenders, "engine/ must run without Blender and the add-on:\n" + "\n".join(offenders)


def test_core_geo_lod2_and_errors_never_import_torch():
    offenders = []
    for name in MODULES:
        if name.startswith(TORCH_FREE):
            chain = chain_to(name, lambda module: top_level(module) == "torch")
            if chain:
                offenders.append(" → ".join(chain))
    assert not offenders, "torch reached from a torch-free module:\n" + "\n".join(offenders)


def test_torch_free_modules_import_without_torch():
    """The same, by running the imports: each module in a fresh interpreter's one session, torch never loaded."""
    names = [name for name in MODULES if name.startswith(TORCH_FREE)]
    script = ("import importlib, sys\n"
              f"for name in {names!r}:\n"
              "    importlib.import_module(name)\n"
              "    if 'torch' in sys.modules:\n"
              "        sys.exit(f'importing {name} loaded torch')\n")
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr.strip().splitlines()[-1:]
    assert len(names) >= 15


def test_the_import_graph_has_no_cycles():
    """Depth-first search over engine modules; a cycle is reported as the chain that closes it."""
    cycles, state = [], {}

    def visit(module, path):
        state[module] = "open"
        for imported, line in GRAPH[module]:
            if imported not in MODULES or imported in parents(module):
                continue  # a package's own __init__ is running already when its module is imported
            step = f"{imported} (line {line} of {module})"
            if state.get(imported) == "open":
                start = next(i for i, entry in enumerate(path) if entry.split(" ")[0] == imported)
                cycles.append(" → ".join([imported] + path[start + 1:] + [step]))
            elif imported not in state:
                visit(imported, path + [step])
        state[module] = "done"

    for name in MODULES:
        if name not in state:
            visit(name, [name])
    assert not cycles, "import cycles in engine/:\n" + "\n".join(cycles)


def test_no_two_parts_of_the_engine_import_each_other():
    """The packages (engine/PKG/) and top-level modules of engine/, each a part: no two import each other, lazily
    or not (the roof and the networks once did, and the settings and the heights)."""
    def part(module: str) -> str:
        return ".".join(module.split(".")[:2])

    uses = {}
    for name, imported in GRAPH.items():
        for module, line in imported:
            if module in MODULES and part(module) not in (part(name), "engine"):
                uses.setdefault(part(name), {}).setdefault(part(module), f"{module} (line {line} of {name})")
    both = [f"{a} imports {b} ({uses[a][b]}) and {b} imports {a} ({uses[b][a]})"
            for a in sorted(uses) for b in sorted(uses[a]) if a < b and a in uses.get(b, {})]
    assert len(uses) >= 10, uses
    assert not both, "parts of the engine that import each other:\n" + "\n".join(both)


def requirement_name(requirement: str) -> str:
    for separator in "=<>!~;[ ":
        requirement = requirement.split(separator)[0]
    return requirement.lower().replace("_", "-")


def requirements_txt(path: Path = REPO / "requirements.txt") -> dict[str, str]:
    lines = (line.split("#")[0].strip() for line in path.read_text().splitlines())
    return {requirement_name(line): line for line in lines if line}


def installer_requirements(path: Path = REPO / "aim2pc_addon" / "common" / "deps.py") -> tuple[dict[str, str], tuple]:
    """deps.py's REQUIREMENTS (import name -> pip requirement) and PROVIDED_BY_BLENDER, read without bpy."""
    values = {}
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id in ("REQUIREMENTS", "PROVIDED_BY_BLENDER"):
                values[node.targets[0].id] = ast.literal_eval(node.value)
    return values["REQUIREMENTS"], values["PROVIDED_BY_BLENDER"]


def test_the_addon_installs_what_requirements_txt_lists():
    """The preferences' installer (deps.REQUIREMENTS) asks pip for requirements.txt's lines, word for word, but
    for what Blender provides itself (numpy); a package added to, dropped from or re-pinned on either side fails."""
    wanted = requirements_txt()
    installed, provided = installer_requirements()
    installer = {requirement_name(requirement): requirement for requirement in installed.values()}
    assert not set(provided) & set(installer), "the installer installs a package Blender provides"
    assert set(provided) <= set(wanted), f"requirements.txt lacks {sorted(set(provided) - set(wanted))}"
    missing = sorted(set(wanted) - set(installer) - set(provided))
    extra = sorted(set(installer) - set(wanted))
    assert not missing, f"requirements.txt lists {missing}, which aim2pc_addon/common/deps.py REQUIREMENTS does not install"
    assert not extra, f"aim2pc_addon/common/deps.py REQUIREMENTS installs {extra}, which requirements.txt does not list"
    differ = [f"deps.py {installer[name]!r} vs requirements.txt {wanted[name]!r}" for name in installer
              if installer[name] != wanted[name]]
    assert not differ, "the installer's pins differ from requirements.txt:\n" + "\n".join(differ)


def test_every_third_party_import_of_the_engine_is_installed():
    """What engine/ imports beyond the standard library is a key of deps.REQUIREMENTS (the add-on checks those
    modules to say what is missing) or provided by Blender; rasterio brings affine, which it depends on."""
    installed, provided = installer_requirements()
    known = set(installed) | set(provided) | {"affine"}
    unknown = sorted(f"{module} (line {line} of {name})" for name in MODULES for module, line in imports_of(name)
                     if not module.startswith("engine") and top_level(module) not in sys.stdlib_module_names
                     and top_level(module) not in known)
    assert not unknown, "engine/ imports what the add-on does not install (deps.REQUIREMENTS):\n" + "\n".join(unknown)
