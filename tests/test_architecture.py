"""The package's structure: imports run one way (dem <- reduced <- studies <- app), nothing below
app/ prints, no module reads another's private names, modules stay small, and both coordinate
maps implement the declared interface."""
import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import rom

PACKAGE = Path(jaxdem_pod.__file__).resolve().parent
LAYERS = {"dem": 0, "reduced": 1, "studies": 2, "app": 3}
MODULES = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str):
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def _imports(path: Path):
    """(imported module, imported names, line) of every import of the package in `path`."""
    tree = ast.parse(path.read_text())
    here = _name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            if target.split(".")[0] == "jaxdem_pod":
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    is_module = (PACKAGE.parent / sub.replace(".", "/")).with_suffix(".py").exists() or \
                        (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                    out.append((sub if is_module else target, alias, node.lineno))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "jaxdem_pod":
                    out.append((alias.name, alias, node.lineno))
    return tree, out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _name(p))
def test_imports_run_downwards(path):
    src = _layer(_name(path))
    if src is None:
        return
    _, imports = _imports(path)
    for target, _, line in imports:
        dst = _layer(target)
        assert dst is None or dst <= src, f"{_name(path)}:{line} imports {target} (layers run dem <- reduced <- studies <- app)"


@pytest.mark.parametrize("path", [p for p in MODULES if _layer(_name(p)) in (0, 1, 2)], ids=lambda p: _name(p))
def test_core_never_prints(path):
    tree = ast.parse(path.read_text())
    calls = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
             and n.func.id == "print"]
    assert not calls, f"{_name(path)} prints at lines {calls}; only app/ prints"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _name(p))
def test_no_private_names_across_modules(path):
    tree, imports = _imports(path)
    aliases = {}
    for target, alias, line in imports:
        if alias.name.startswith("_") and not alias.name.startswith("__"):
            pytest.fail(f"{_name(path)}:{line} imports the private name {alias.name} from {target}")
        if target.endswith(alias.name):  # a module bound to a name
            aliases[alias.asname or alias.name] = target
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            attr = node.attr
            assert not (attr.startswith("_") and not attr.startswith("__")), \
                f"{_name(path)}:{node.lineno} uses {node.value.id}.{attr}, private to {aliases[node.value.id]}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _name(p))
def test_modules_stay_small(path):
    n = len(path.read_text().splitlines())
    assert n <= 400, f"{_name(path)} has {n} lines (limit 400): split it by responsibility"


def test_both_maps_implement_the_coordinate_map_interface(block, material):
    n = block.n_spheres
    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    model, _ = md.build_model(block, material, ld.LoadBuilder(n).fix(fixed).build(), 7.545e-7)
    basis = np.zeros((3 * model.n_spheres, 2))
    free = np.flatnonzero(np.asarray(model.free))
    basis[free[0], 0] = basis[free[1], 1] = 1.0
    declared = {name: inspect.signature(getattr(dy.CoordinateMap, name))
                for name in dir(dy.CoordinateMap) if not name.startswith("_") and callable(getattr(dy.CoordinateMap, name))}
    assert {"displacement", "velocity", "rows", "project", "accelerate", "kinetic_energy", "coordinates"} <= set(declared)
    for cmap in (dy.full_map(model), rom.reduced_map(model, basis)):
        assert isinstance(cmap, dy.CoordinateMap)
        for name, sig in declared.items():
            assert list(inspect.signature(getattr(type(cmap), name)).parameters) == list(sig.parameters), name
