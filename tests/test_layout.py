"""The package's layering: imports run one way (dem <- reduced <- studies <- app), nothing below
app/ prints, and the modules stay small."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxdem_pod"
LAYERS = ("dem", "reduced", "studies", "app")
MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.parent != PACKAGE)


def _layer(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0]


def _imported_layers(path: Path) -> set[str]:
    """Layers of jaxdem_pod that ``path`` imports, at module level or inside functions."""
    out = set()
    package = path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else ()
            parts = (*base, *(node.module or "").split(".")) if node.module else base
            names = [(*parts, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            names = [tuple(a.name.split(".")) for a in node.names]
        else:
            continue
        for name in names:
            if name[0] == "jaxdem_pod" and len(name) > 1 and name[1] in LAYERS:
                out.add(name[1])
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_run_downwards(path):
    layer = _layer(path)
    above = set(LAYERS[LAYERS.index(layer) + 1:])
    assert not (_imported_layers(path) & above), f"{path.name} imports {sorted(_imported_layers(path) & above)}"


@pytest.mark.parametrize("path", [p for p in MODULES if _layer(p) != "app"],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_nothing_below_app_prints(path):
    calls = [n for n in ast.walk(ast.parse(path.read_text()))
             if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"]
    assert not calls, f"{path.name} prints (line {calls[0].lineno})" if calls else ""


# dem/ and reduced/ are split in the engine's own refactor (issue 15).
@pytest.mark.parametrize("path", [p for p in MODULES if _layer(p) in ("app", "studies")],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_stay_under_400_lines(path):
    assert len(path.read_text().splitlines()) < 400
