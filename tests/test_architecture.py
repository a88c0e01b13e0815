"""The layering of poppy_ctrl, read from the source: every import statement of every module (ast; imports inside
functions included, imports under ``if TYPE_CHECKING:`` left out: they never run) must go down the layers, form
no cycle, and keep each vendor library in its adapter modules (docs/development.md, Layout).

Importing ``poppy_ctrl.a.b.c`` also runs the ``__init__`` of ``poppy_ctrl.a.b`` and ``poppy_ctrl.a``: those count
as imports too (but a module's own packages, which run before it anyway, do not). The last tests run the same
rules on small synthetic packages, so each rule is shown to catch the violation it is for.
"""

from __future__ import annotations

import ast
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "poppy_ctrl"

# The layers, lowest first. A module's unit is its subpackage of poppy_ctrl (``walking``), or its own name for a
# module at the top (``io``); robot_io is two units: its core (the package, the robot interface and the Move
# writer, which trajopt and walking use) and its back ends (every other robot_io module, e.g. pypot_robot.py).
# A unit may import the units of lower layers; units of one layer import each other only as INTRA_LAYER says.
ROBOT_IO_CORE = frozenset({"poppy_ctrl.robot_io", "poppy_ctrl.robot_io.interface", "poppy_ctrl.robot_io.pypot_move"})
LAYERS = (
    ("poppy_ctrl", "exceptions", "environment", "interrupt"),
    ("io", "codegen"),
    ("model",),
    ("kinematics",),
    ("robot_io.core",),
    ("ik", "qp"),
    ("trajopt", "control"),
    ("walking",),
    ("sim",),
    ("robot_io", "viewer", "analysis", "scenarios"),
    ("sweep",),
    ("cli",),
    ("__main__",),
)
INTRA_LAYER = frozenset({("ik", "qp")})  # (importer, imported): the QP IK solves with the QP layer
# Vendor library -> the module prefixes that may import it ("poppy_ctrl.sim" = sim/ and everything in it).
VENDORS = {
    "mujoco": ("poppy_ctrl.sim",),
    "pypot": ("poppy_ctrl.robot_io",),  # and only a back end (ROBOT_IO_CORE excluded below)
    "placo": (
        "poppy_ctrl.ik.placo_ik",
        "poppy_ctrl.control.placo_stepper",
        "poppy_ctrl.walking.placo_tracker",
        "poppy_ctrl.walking.placo_walk",
    ),
    "dask": ("poppy_ctrl.sweep",),
    "distributed": ("poppy_ctrl.sweep",),
    "meshcat": ("poppy_ctrl.viewer",),
    "casadi": ("poppy_ctrl.trajopt", "poppy_ctrl.codegen"),
    "proxsuite": ("poppy_ctrl.qp.backends",),
    "qpsolvers": ("poppy_ctrl.qp.backends",),
    "daqp": ("poppy_ctrl.qp.backends",),
}
VENDOR_EXCLUDED = {"pypot": ROBOT_IO_CORE}
# Outside the package, scripts reach these libraries only through poppy_ctrl's adapters (tests may import them).
SCRIPT_DIRS = ("experiments", "scripts")
SCRIPT_VENDORS = ("mujoco", "pypot", "placo", "dask", "distributed")
WALKING_NEVER = ("poppy_ctrl.sim", "mujoco", "pypot")  # the stabiliser and estimator live in walking/


@dataclass(frozen=True)
class Import:
    """One import of ``module`` (file ``path``, line ``line``): ``target`` is a poppy_ctrl module or the top-level
    name of a library; ``deferred``: inside a function; ``via``: set when ``target`` is a package ``__init__``
    run by importing its submodule ``via``."""

    module: str
    path: str
    line: int
    target: str
    deferred: bool = False
    via: str = ""

    @property
    def internal(self) -> bool:
        return self.target == PACKAGE or self.target.startswith(PACKAGE + ".")

    def __str__(self) -> str:
        how = " (in a function)" if self.deferred else ""
        via = f" (its __init__, run by importing {self.via})" if self.via else ""
        return f"{self.module} ({self.path}:{self.line}) imports {self.target}{via}{how}"


def modules_of(root: Path, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of ``package`` under ``root``."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _statements(tree: ast.AST):
    """(import statement, inside a function) for every import that can run, TYPE_CHECKING blocks left out."""
    stack = [(tree, False)]
    while stack:
        node, deferred = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node, deferred
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            children = node.orelse
        else:
            children = list(ast.iter_child_nodes(node))
        inner = deferred or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        stack.extend((child, inner) for child in reversed(children))


def _nearest_module(name: str, modules) -> str:
    while name not in modules and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def imports_of(module: str, path: Path, modules, root: Path) -> list[Import]:
    """Every import of ``module`` (see :class:`Import`), the package ``__init__``s it runs included."""
    rel = str(path.relative_to(root))
    is_package = path.name == "__init__.py"
    found: list[Import] = []
    for node, deferred in _statements(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            base = node.module or ""
            if node.level:
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - node.level + 1]
                base = ".".join([*package, base] if base else package)
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        for name in dict.fromkeys(names):
            if name == PACKAGE or name.startswith(PACKAGE + "."):
                target = _nearest_module(name, modules)
                found.append(Import(module, rel, node.lineno, target, deferred))
                parent = target
                while "." in parent:  # the __init__s of the packages above target, but the importer's own
                    parent = parent.rsplit(".", 1)[0]
                    if parent != PACKAGE and not (module == parent or module.startswith(parent + ".")):
                        found.append(Import(module, rel, node.lineno, parent, deferred, via=target))
            else:
                found.append(Import(module, rel, node.lineno, name.split(".")[0], deferred))
    return [i for i in found if i.target != module]


def scan(root: Path, package: str = PACKAGE) -> list[Import]:
    modules = modules_of(root, package)
    return [imp for module, path in modules.items() for imp in imports_of(module, path, modules, root)]


def unit_of(module: str) -> str:
    """The layer unit of a poppy_ctrl module (see LAYERS)."""
    if module in ROBOT_IO_CORE:
        return "robot_io.core"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


RANK = {unit: rank for rank, layer in enumerate(LAYERS) for unit in layer}


def unplaced_modules(imports: list[Import], modules) -> list[str]:
    return [f"{m}: its unit {unit_of(m)!r} is in no layer of LAYERS" for m in modules if unit_of(m) not in RANK]


def layer_violations(imports: list[Import]) -> list[str]:
    """Project imports that do not go down the layers (function-level imports included)."""
    out = []
    for imp in imports:
        if not imp.internal:
            continue
        src, dst = unit_of(imp.module), unit_of(imp.target)
        if src == dst or src not in RANK or dst not in RANK:
            continue
        if RANK[dst] < RANK[src] or (RANK[dst] == RANK[src] and (src, dst) in INTRA_LAYER):
            continue
        which = "a higher layer" if RANK[dst] > RANK[src] else "the same layer"
        out.append(f"{imp}: {src} may not import {dst}, {which}")
    return out


def vendor_violations(imports: list[Import], vendors=VENDORS) -> list[str]:
    out = []
    for imp in imports:
        allowed = vendors.get(imp.target)
        if allowed is None:
            continue
        inside = any(imp.module == p or imp.module.startswith(p + ".") for p in allowed)
        if not inside or imp.module in VENDOR_EXCLUDED.get(imp.target, ()):
            places = ", ".join(allowed)
            extra = " (not its core modules)" if imp.target in VENDOR_EXCLUDED else ""
            out.append(f"{imp}: {imp.target} may be imported only in {places}{extra}")
    return out


def cycles(imports: list[Import], deferred: bool = True, key=lambda m: m) -> list[str]:
    """The import cycles (strongly connected components) among poppy_ctrl modules, or among their units with
    ``key=unit_of``; ``deferred=False`` counts module-level imports only. One message per cycle."""
    edges: dict[str, dict[str, Import]] = {}
    for imp in imports:
        if imp.internal and (deferred or not imp.deferred) and key(imp.module) != key(imp.target):
            edges.setdefault(key(imp.module), {}).setdefault(key(imp.target), imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                members = set(component)
                lines = [str(i) for a in sorted(members) for b, i in sorted(edges.get(a, {}).items()) if b in members]
                found.append(f"cycle between {', '.join(sorted(members))}: " + "; ".join(lines))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def script_imports(root: Path) -> list[Import]:
    out = []
    for folder in SCRIPT_DIRS:
        for path in sorted((root / folder).glob("*.py")) if (root / folder).is_dir() else []:
            module = f"{folder}/{path.name}"
            out += imports_of(module, path, {}, root)
    return out


def _report(violations: list[str]) -> str:
    return f"{len(violations)} violation(s):\n  " + "\n  ".join(violations)


# --------------------------------------------------------------------------------------------- poppy_ctrl
@pytest.fixture(scope="module")
def imports() -> list[Import]:
    return scan(ROOT)


def test_the_scan_sees_the_package(imports):
    modules = modules_of(ROOT)
    assert len(modules) > 100 and "poppy_ctrl.walking.checks" in modules
    edges = {(i.module, i.target) for i in imports}
    assert ("poppy_ctrl.walking.checks", "poppy_ctrl.qp.backends") in edges  # module level
    assert ("poppy_ctrl.viewer.scene", "poppy_ctrl.viewer.html") in edges  # in a function (Scene.to_html)
    assert ("poppy_ctrl.trajopt.pypot_move", "poppy_ctrl.robot_io") in edges  # the package __init__ it runs
    assert ("poppy_ctrl.viewer.html", "poppy_ctrl.viewer.scene") not in edges  # under TYPE_CHECKING only


def test_every_module_is_in_a_layer(imports):
    bad = unplaced_modules(imports, modules_of(ROOT))
    assert not bad, _report(bad)


def test_imports_go_down_the_layers(imports):
    bad = layer_violations(imports)
    assert not bad, _report(bad)


def test_no_import_cycle_between_packages(imports):
    bad = cycles(imports, key=unit_of)
    assert not bad, _report(bad)


@pytest.mark.parametrize("deferred", [False, True], ids=["module-level", "function-level-included"])
def test_no_import_cycle_between_modules(imports, deferred):
    bad = cycles(imports, deferred=deferred)
    assert not bad, _report(bad)


def test_vendor_libraries_stay_in_their_adapters(imports):
    bad = vendor_violations(imports)
    assert not bad, _report(bad)


def test_walking_never_imports_the_simulator_or_a_robot_vendor(imports):
    bad = [
        f"{i}: walking/ never imports {i.target}"
        for i in imports
        if unit_of(i.module) == "walking" and any(i.target == p or i.target.startswith(p + ".") for p in WALKING_NEVER)
    ]
    assert not bad, _report(bad)


def test_scripts_reach_vendors_only_through_the_package():
    vendors = {v: () for v in SCRIPT_VENDORS}
    bad = vendor_violations(script_imports(ROOT), vendors)
    assert not bad, _report(bad)


# --------------------------------------------------------------------------------------------- the rules catch
def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in {"poppy_ctrl/__init__.py": "", **files}.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        for parent in path.relative_to(tmp_path).parents:
            if parent.parts and not (tmp_path / parent / "__init__.py").exists():
                (tmp_path / parent / "__init__.py").write_text("")
        path.write_text(textwrap.dedent(text))
    return tmp_path


def test_an_upward_import_is_caught_even_inside_a_function(tmp_path):
    root = _tree(
        tmp_path,
        {
            "poppy_ctrl/walking/engine.py": "def run():\n    from poppy_ctrl.sim.replay import replay\n",
            "poppy_ctrl/sim/replay.py": "from poppy_ctrl.walking import engine\n",
        },
    )
    imports = scan(root)
    bad = layer_violations(imports)
    assert len(bad) == 2 and all("poppy_ctrl.walking.engine (poppy_ctrl/walking/engine.py:2)" in b for b in bad)
    assert any("imports poppy_ctrl.sim.replay (in a function): walking may not import sim" in b for b in bad)
    assert any("imports poppy_ctrl.sim (its __init__" in b for b in bad)
    (cycle,) = cycles(imports)
    assert "poppy_ctrl.sim.replay, poppy_ctrl.walking.engine" in cycle
    assert cycles(imports, deferred=False) == []  # the cycle closes only through the function-level import
    assert cycles(imports, key=unit_of)


def test_a_same_layer_import_and_a_module_cycle_are_caught(tmp_path):
    root = _tree(
        tmp_path,
        {
            "poppy_ctrl/viewer/a.py": "from . import b\nfrom poppy_ctrl.analysis import workspace\n",
            "poppy_ctrl/viewer/b.py": "import poppy_ctrl.viewer.a\n",
            "poppy_ctrl/analysis/workspace.py": "",
            "poppy_ctrl/ik/qp.py": "from poppy_ctrl.qp import backends\n",  # allowed: INTRA_LAYER
            "poppy_ctrl/qp/backends.py": "",
        },
    )
    imports = scan(root)
    assert layer_violations(imports) == [
        "poppy_ctrl.viewer.a (poppy_ctrl/viewer/a.py:2) imports poppy_ctrl.analysis.workspace: "
        "viewer may not import analysis, the same layer",
        "poppy_ctrl.viewer.a (poppy_ctrl/viewer/a.py:2) imports poppy_ctrl.analysis (its __init__, run by "
        "importing poppy_ctrl.analysis.workspace): viewer may not import analysis, the same layer",
    ]
    (cycle,) = cycles(imports, deferred=False)
    assert cycle.startswith("cycle between poppy_ctrl.viewer.a, poppy_ctrl.viewer.b: ")
    assert "poppy_ctrl.viewer.b (poppy_ctrl/viewer/b.py:1) imports poppy_ctrl.viewer.a" in cycle


def test_vendors_outside_their_adapters_are_caught(tmp_path):
    root = _tree(
        tmp_path,
        {
            "poppy_ctrl/walking/estimator.py": "import numpy\nif True:\n    import mujoco.viewer\n",
            "poppy_ctrl/robot_io/interface.py": "def connect():\n    from pypot.robot import from_json\n",
            "poppy_ctrl/robot_io/pypot_robot.py": "import pypot.dynamixel\n",  # a back end: allowed
            "poppy_ctrl/sweep/run.py": "import dask.distributed\nfrom distributed import Client\n",  # allowed
            "poppy_ctrl/cli/sweep.py": "import dask\n",
            "poppy_ctrl/ik/placo_ik.py": "import placo\n",  # allowed
            "poppy_ctrl/ik/other.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import placo\n",
        },
    )
    bad = vendor_violations(scan(root))
    assert bad == [
        "poppy_ctrl.cli.sweep (poppy_ctrl/cli/sweep.py:1) imports dask: dask may be imported only in poppy_ctrl.sweep",
        "poppy_ctrl.robot_io.interface (poppy_ctrl/robot_io/interface.py:2) imports pypot (in a function): pypot may "
        "be imported only in poppy_ctrl.robot_io (not its core modules)",
        "poppy_ctrl.walking.estimator (poppy_ctrl/walking/estimator.py:3) imports mujoco: mujoco may be imported "
        "only in poppy_ctrl.sim",
    ]
