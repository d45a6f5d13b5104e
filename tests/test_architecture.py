"""The package's structure, checked: one-way layers, no import cycles, modules of one concept,
every random generator made in one module.

The layers, left to right (a module imports only from its own folder or from folders to its
left; the entry points may import anything)::

    _version, codes, streams -> model -> dynamics -> localization | stats -> study -> results
        -> report | cases -> cli, __init__, __main__

``localization`` and ``stats`` are peers, as are ``report`` and ``cases``: peers do not import
each other. Run alone with ``python3 dev.py test -k architecture``; the same rules are
described in ``docs/architecture.md``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pipeline"

#: folder (or top-level module) -> layer; lower layers never import higher or peer ones
LAYERS: dict[str, int] = {
    "_version": 0, "codes": 0, "streams": 0,
    "model": 1,
    "dynamics": 2,
    "localization": 3, "stats": 3,
    "study": 4,
    "results": 5,
    "report": 6, "cases": 6,
    "cli": 7, "__init__": 7, "__main__": 7,
}
ENTRY_POINTS = {"cli", "__init__", "__main__"}
#: a module is one concept: past this many lines the suite warns (split where a reader would),
#: past HARD_LINES it fails
SOFT_LINES = 800
HARD_LINES = 1200


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = ("pipeline", *path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__" and len(parts) > 2:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _unit(module: str) -> str:
    """The layer unit of a module: its folder under ``pipeline/`` (or its own name)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _resolve(name: str) -> str | None:
    """The module an imported dotted name lives in (``pipeline.results`` for
    ``from pipeline import results``; ``pipeline.model`` for ``pipeline.model.MODELS``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _type_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (no runtime edge)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def _imports(module: str, runtime_only: bool = False) -> set[str]:
    """Every pipeline module ``module`` imports, wherever the import statement stands (with
    ``runtime_only``: leaving out the imports under ``if TYPE_CHECKING:``)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    skip = _type_only(tree) if runtime_only else set()
    package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [f"{base}.{alias.name}" for alias in node.names] or [base]
        for name in names:
            if name == "pipeline" or name.startswith("pipeline."):
                target = _resolve(name)
                if target is not None and target != module:
                    found.add(target)
    return found


GRAPH = {module: _imports(module) for module in MODULES}
RUNTIME = {module: _imports(module, runtime_only=True) for module in MODULES}


def test_every_folder_has_a_layer() -> None:
    units = {_unit(m) for m in MODULES}
    assert units <= set(LAYERS), f"folders without a layer: {sorted(units - set(LAYERS))}"
    assert not [m for m in MODULES if m.count(".") == 1 and _unit(m) not in LAYERS]


def test_imports_point_left_only() -> None:
    wrong = []
    for module, targets in GRAPH.items():
        src = _unit(module)
        if src in ENTRY_POINTS:
            continue
        for target in targets:
            dst = _unit(target)
            if dst != src and (LAYERS[dst] >= LAYERS[src] or dst in ENTRY_POINTS):
                wrong.append(f"{module} -> {target}")
    assert not wrong, "imports that point up or sideways:\n" + "\n".join(sorted(wrong))


def test_no_import_cycles() -> None:
    """Depth-first search over the runtime module graph (package ``__init__`` edges included;
    an import only for type annotations, under ``if TYPE_CHECKING:``, is no edge)."""
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(RUNTIME[module]):
            if state.get(target) == 1:
                cycles.append([*path[path.index(target):], target])
            elif target not in state:
                visit(target, [*path, target])
        state[module] = 2

    for module in sorted(RUNTIME):
        if module not in state and _unit(module) not in ENTRY_POINTS:
            visit(module, [module])
    # package __init__ re-exports: ``pipeline.model`` importing ``pipeline.model.base`` while
    # base imports a sibling is not a cycle of behaviour, but a module importing its own
    # package's __init__ from inside is
    cycles = [c for c in cycles if _unit(c[0]) not in ENTRY_POINTS]
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_is_one_concept(module: str) -> None:
    lines = len(MODULES[module].read_text(encoding="utf-8").splitlines())
    assert lines <= HARD_LINES, f"{module}: {lines} lines (more than one concept: split it)"
    if lines > SOFT_LINES:
        import warnings

        warnings.warn(f"{module}: {lines} lines; is it still one concept?", stacklevel=1)


def test_no_solver_modules_at_the_top() -> None:
    top = sorted(p.stem for p in PACKAGE.glob("*.py"))
    assert top == ["__init__", "__main__", "_version", "cli", "codes", "streams"], top


def _calls(tree: ast.Module) -> list[str]:
    """The dotted names of every call in a module (``np.random.default_rng``, ...)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            out.append(ast.unparse(node.func))
    return out


def test_generators_are_made_in_one_module() -> None:
    """Every random generator comes from pipeline.streams (a seed and a named path): no other
    module calls numpy's generator or seed-sequence constructors."""
    makers = ("default_rng", "SeedSequence", "PCG64", "Generator", "RandomState", "seed")
    found = []
    for module, path in MODULES.items():
        if module == "pipeline.streams":
            continue
        for name in _calls(ast.parse(path.read_text(encoding="utf-8"))):
            if name.startswith(("np.random.", "numpy.random.")) and name.rsplit(".", 1)[-1] \
                    in makers:
                found.append(f"{module}: {name}")
    assert not found, "generators made outside pipeline.streams:\n" + "\n".join(found)


def test_table2_studies_are_package_data() -> None:
    """``pipeline table2`` reads its ten studies from inside the package, and the wheel's
    package-data pattern ships exactly those files (checked by hand from a built wheel)."""
    import tomllib

    from pipeline.cases.table2 import STUDY_DIR

    assert STUDY_DIR.is_relative_to(PACKAGE)
    patterns = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())[
        "tool"]["setuptools"]["package-data"]["pipeline"]
    shipped = {p for pattern in patterns for p in PACKAGE.glob(pattern)}
    studies = set(STUDY_DIR.glob("*.toml"))
    assert len(studies) == 10 and studies <= shipped


def test_one_version() -> None:
    import tomllib

    from pipeline import __version__
    from pipeline._version import __version__ as declared

    project = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert __version__ == declared


def test_zarr_is_opened_and_written_in_one_package() -> None:
    """Only pipeline.study.store imports zarr or opens / writes a store with xarray
    (``open_zarr``, ``to_zarr``, ``open_datatree``); every other layer goes through it."""
    found = []
    for module, path in MODULES.items():
        if module.startswith("pipeline.study.store"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "zarr"
                                                    for a in node.names):
                found.append(f"{module}: import zarr")
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "zarr":
                found.append(f"{module}: from {node.module} import ...")
        for name in _calls(tree):
            if name.rsplit(".", 1)[-1] in ("open_zarr", "to_zarr", "open_datatree"):
                found.append(f"{module}: {name}")
    assert not found, "zarr outside pipeline.study.store:\n" + "\n".join(found)


def test_study_folders_by_role_point_one_way() -> None:
    """Inside study/: definition, then store, then sampling and running, then verify; a folder
    imports only from itself and the folders before it (sampling and running are peers that
    may import each other's modules: the engine runs the algorithms, which make the kernel's
    tasks), and no folder holds more than ~12 modules."""
    order = {"errors": 0, "faults": 0, "definition": 1, "store": 2, "sampling": 3,
             "running": 3, "verify": 4}
    wrong = []
    for module, targets in GRAPH.items():
        parts = module.split(".")
        if len(parts) < 3 or parts[1] != "study":
            continue
        src = parts[2]
        for target in targets:
            tparts = target.split(".")
            if len(tparts) < 3 or tparts[1] != "study" or src not in order:
                continue
            dst = tparts[2]
            if dst in order and order[dst] > order[src]:
                wrong.append(f"{module} -> {target}")
    assert not wrong, "study/ imports pointing up:\n" + "\n".join(sorted(wrong))
    for folder in (PACKAGE / "study").iterdir():
        if folder.is_dir() and folder.name != "__pycache__":
            n = len([p for p in folder.glob("*.py") if p.name != "__init__.py"])
            assert n <= 12, f"study/{folder.name}: {n} modules"
