"""The package layout: the paper's parts as packages, imports only downward, no cycles, no
private names taken from another module, no pointers outside the repository."""

import ast
import importlib
import pkgutil
import re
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


def _absolute_target(node: ast.ImportFrom, package: str) -> str:
    """The absolute module name a `from ... import` names, from inside `package`."""
    if not node.level:
        return node.module or ""
    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path) -> list[str]:
    """The fmocap_jax modules (absolute names) that one file imports."""
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    package = ".".join(rel.parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            target = _absolute_target(node, package)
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


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _is_module(name: str) -> bool:
    path = PACKAGE.parent / name.replace(".", "/")
    return path.is_dir() or path.with_suffix(".py").exists()


def _private_imports(module: str, path: Path) -> list[str]:
    """The private names `module` takes from other fmocap_jax modules: a name with a leading underscore
    imported (`from X import _name`) or read as an attribute of an imported module (`X._name`), and
    private modules (`_name.py`) imported from outside their own package."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]

    def outside_private_module(target: str) -> bool:
        parts = target.split(".")
        return any(_is_private(part) and not (package + ".").startswith(".".join(parts[:i]) + ".")
                   for i, part in enumerate(parts))

    found, bound = [], {}
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _absolute_target(node, package)
            if not (target == "fmocap_jax" or target.startswith("fmocap_jax.")):
                continue
            for alias in node.names:
                full = f"{target}.{alias.name}"
                if _is_module(full):
                    bound[alias.asname or alias.name] = full
                    private = outside_private_module(full)
                else:
                    private = _is_private(alias.name) or outside_private_module(target)
                if private:
                    found.append(f"{module}: {full}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("fmocap_jax"):
                    bound[alias.asname or alias.name] = alias.name
                    if outside_private_module(alias.name):
                        found.append(f"{module}: {alias.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound \
                and _is_private(node.attr):
            found.append(f"{module}: {bound[node.value.id]}.{node.attr}")
    return found


def test_no_private_names_cross_modules():
    """A leading underscore means "this module's own": no other module imports it (a name you share
    is public, in the `__all__` of its module). A private module (`_common.py`) is its package's own:
    modules of that package (and of its subpackages) may import it, nothing outside."""
    found = [hit for module, path in _modules() for hit in _private_imports(module, path)]
    assert found == []


# Pointers that lead nowhere for a reader of this repository: an issue number, or a document that is
# not in it (the conventions and formats the code relies on are in docs/).
_DANGLING = re.compile(r"\bissues?\s+#?\d|shared/(?:reference|style|paper)\b|\.\./shared\b"
                       r"|(?<!docs/)\b(?:frankmocap-conventions|smplx-format|mediapipe)\.md\b", re.IGNORECASE)


def test_no_pointers_outside_the_repository():
    root = PACKAGE.parent
    dangling = []
    for folder in ("fmocap_jax", "experiments", "tests"):
        for path in sorted((root / folder).rglob("*.py")):
            for number, line in enumerate(path.read_text().splitlines(), 1):
                if _DANGLING.search(line):
                    dangling.append(f"{path.relative_to(root)}:{number}: {line.strip()}")
    assert dangling == []
    for page in ("frankmocap-conventions", "smplx-format"):  # where the code's docstrings point
        assert (root / "docs" / f"{page}.md").is_file(), page
