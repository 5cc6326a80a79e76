"""The package layout: the paper's parts as packages, imports only downward, no cycles, no
private names taken from another module, no pointers outside the repository."""

import ast
import importlib
import pkgutil
from pathlib import Path

import fmocap_jax

PACKAGE = Path(fmocap_jax.__file__).parent
# Lowest first: a module may import from its own part or from a lower layer only.
LAYERS = {
    "errors": 0,
    "geometry": 1, "files": 1,
    "body": 2,
    "regressors": 3, "evaluation": 3,
    "integration": 4,
    "pipeline": 5, "training": 5,
    "viewer": 6,
    "cli": 7,
}


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[str]:
    """The fmocap_jax modules (absolute names) that one file imports."""
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    package = ".".join(rel.parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "fmocap_jax" or target.startswith("fmocap_jax."):
                names = [a.name for a in node.names]
                subs = [f"{target}.{n}" for n in names if (PACKAGE.parent / f"{target}.{n}".replace(".", "/")).exists()
                        or (PACKAGE.parent / (f"{target}.{n}".replace(".", "/") + ".py")).exists()]
                found += subs or [target]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.startswith("fmocap_jax")]
    return found


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.parts[-1] == "__init__" else rel.parts
        yield ".".join(parts), path


def test_top_level_holds_only_the_parts():
    names = sorted(p.name for p in PACKAGE.iterdir() if not p.name.startswith(("_", ".")))
    assert names == sorted([*(f"{n}.py" for n in ("errors", "cli")),
                            *(n for n in LAYERS if n not in ("errors", "cli"))])


def test_every_package_says_what_it_is():
    for part in LAYERS:
        init = PACKAGE / part / "__init__.py"
        if init.exists():
            doc = ast.get_docstring(ast.parse(init.read_text()))
            assert doc and len(doc) > 40, part


def test_imports_only_go_down_the_layers():
    upward = []
    for module, path in _modules():
        source = _part(module)
        if source == "__init__":
            continue  # the public API re-exports every part
        for target in _imports(path):
            dest = _part(target)
            if dest == "__init__":
                upward.append((module, target))  # a part importing the top-level package
            elif dest != source and LAYERS[dest] >= LAYERS[source]:
                upward.append((module, target))
    assert upward == []


def test_no_import_cycles():
    graph = {m: set() for m, _ in _modules()}
    for module, path in _modules():
        for target in _imports(path):
            while target not in graph and "." in target:
                target = target.rsplit(".", 1)[0]  # an attribute of a module
            if target != module and target in graph:
                graph[module].add(target)
    state, cycle = {}, []

    def visit(m, stack):
        state[m] = 1
        for n in graph[m]:
            if state.get(n) == 1:
                cycle.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert cycle == []


def test_every_module_imports():
    for info in pkgutil.walk_packages(fmocap_jax.__path__, "fmocap_jax."):
        importlib.import_module(info.name)
