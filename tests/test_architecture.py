"""The architecture, checked statically: the import direction reachset -> nbody -> sweeps ->
figures, no CLI module imported from below, no import cycle between modules, a repository that
cites nothing outside itself, and the packaging habits (one version source, SPDX license).

The import graph is built with `ast` from the source tree (nothing is imported), from every
`import` statement, at module level or inside functions (a lazy import is still a dependency);
only imports under `if TYPE_CHECKING:` are left out.
"""

import ast
import importlib.metadata
import re
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("reachset", "nbody", "sweeps", "figures")
# what each layer may not import (its own layer and the ones below it are fine)
FORBIDDEN = {
    "reachset": ("nbody", "sweeps", "figures"),
    "nbody": ("sweeps", "figures"),
    "sweeps": ("figures",),
    "figures": (),
}
CLI = "sweeps.cli"
CLI_ENTRY_POINTS = {"sweeps.__main__"}  # `python -m sweeps` runs the CLI


def module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the four packages."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


MODULES = module_files()


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.attr if isinstance(test, ast.Attribute) else getattr(test, "id", None)
            if name == "TYPE_CHECKING":
                skipped.update(id(child) for stmt in node.body for child in ast.walk(stmt))
    return skipped


def _resolve(name: str) -> str | None:
    """The longest prefix of a dotted name that is a module of the tree (None: outside it)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in MODULES:
            return candidate
    return None


def imports_of(module: str) -> set[str]:
    """Modules of the tree that `module` imports (edges of the graph)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"), str(MODULES[module]))
    skipped = _type_checking_nodes(tree)
    here = module if _is_package(module) else module.rpartition(".")[0]
    targets = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            targets.update(_resolve(alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                # `from pkg import sub` imports the submodule pkg.sub if there is one
                targets.add(
                    _resolve(f"{base}.{alias.name}")
                    if f"{base}.{alias.name}" in MODULES
                    else _resolve(base)
                )
    targets.discard(None)
    targets.discard(module)
    return targets


GRAPH = {module: imports_of(module) for module in MODULES}


def _top(module: str) -> str:
    return module.split(".")[0]


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


@pytest.mark.parametrize("layer", PACKAGES)
def test_import_direction(layer):
    """reachset -> nbody -> sweeps -> figures: no layer imports one above it."""
    bad = sorted(
        f"{module} imports {target}"
        for module, targets in GRAPH.items()
        if _top(module) == layer
        for target in targets
        if _top(target) in FORBIDDEN[layer]
    )
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_cli_is_imported_only_by_the_cli():
    """No module outside sweeps/cli (studies, engine, benchmarks, figures) imports the CLI."""
    bad = sorted(
        f"{module} imports {target}"
        for module, targets in GRAPH.items()
        if not _inside(module, CLI) and module not in CLI_ENTRY_POINTS
        for target in targets
        if _inside(target, CLI)
    )
    assert not bad, "CLI modules imported from below:\n" + "\n".join(bad)


def strongly_connected_components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative); components with more than one module are cycles."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def _describe(component: list[str]) -> str:
    members = set(component)
    edges = sorted(f"{a} -> {b}" for a in component for b in GRAPH[a] if b in members)
    return "{" + ", ".join(component) + "}: " + "; ".join(edges)


def test_scc_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    cycles = [c for c in strongly_connected_components(graph) if len(c) > 1]
    assert cycles == [["a", "b", "c"]]


def test_no_import_cycle():
    """No two modules import each other, directly or through others. A package's __init__
    re-exporting its submodules is an edge like any other."""
    cycles = [c for c in strongly_connected_components(GRAPH) if len(c) > 1]
    assert not cycles, "import cycles:\n" + "\n".join(_describe(c) for c in cycles)


def test_graph_sees_known_edges():
    """Guard against a scanner that sees nothing: edges that must exist are found."""
    assert "reachset.flow" in GRAPH["reachset"]
    assert "nbody.lwr4" in GRAPH["nbody"]
    assert sum(len(targets) for targets in GRAPH.values()) > 50


# --- the repository is self-contained ---------------------------------------------------------

# paths and notes that live outside the repository (spelled in pieces so this file does not match)
OUTSIDE = re.compile(
    r"\.\./"
    + "shared"
    + r"|\b("
    + "|".join(["NOTES", "INTERFACE", "STYLE", "ENVIRONMENT"])
    + r")\.md\b"
)


def tracked_text_files() -> list[Path]:
    try:
        names = (
            subprocess.run(
                ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
            )
            .stdout.decode()
            .split("\0")
        )
        files = [ROOT / name for name in names if name]
    except (OSError, subprocess.SubprocessError):  # not a git checkout: every file of the tree
        files = [p for p in ROOT.rglob("*") if p.is_file() and ".git" not in p.parts]
    return [p for p in files if p.is_file()]


def test_no_reference_outside_the_repository():
    """Everything the code, tests and docs cite lives in the repository (docs/)."""
    bad = []
    for path in tracked_text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary (figures, NetCDF)
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not bad, "references outside the repository:\n" + "\n".join(bad)


def test_docs_exist():
    for name in ("theory.md", "cli.md", "data.md", "sweeps.md", "guarantees.md", "performance.md"):
        assert (ROOT / "docs" / name).is_file(), name


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def test_doc_links_resolve():
    """Every relative link of README.md and docs/*.md points to a file of the repository, and
    every #anchor to a heading of that file."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    bad = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+://", target):
                continue
            name, _, anchor = target.partition("#")
            path = (page.parent / name).resolve() if name else page
            if not path.exists():
                bad.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and path.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", path.read_text(encoding="utf-8"), re.M)
                if anchor not in {_slug(h) for h in headings}:
                    bad.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not bad, "broken links:\n" + "\n".join(bad)


def test_ci_runs_the_readme_test_command():
    """.ci/run runs Quickstart step 2 (install the test extra, then pytest), and lints first."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    command = "python -m pip install -q -e '.[test]' && python -m pytest"
    assert command in readme
    ci = [
        line.strip()
        for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert "set -euo pipefail" in ci  # every step's failure (pytest's exit 5 too) fails CI
    steps = [line for line in ci if line.startswith(("python", "ruff"))]
    assert steps == [
        "python -m pip install -q -e '.[test]'",
        "ruff check .",
        "ruff format --check .",
        "python -m pytest",
    ]


def test_data_doc_names_every_registered_variable():
    """docs/data.md lists every variable a sweep or the map can write (the quantity registry)."""
    from sweeps.studies import joint_quantities as jq

    text = (ROOT / "docs" / "data.md").read_text(encoding="utf-8")
    every = jq.Options(True, (), jq.PROBLEMS)
    missing = sorted(
        v.name
        for q in jq.REGISTRY.values()
        for v in q.variables_for(every)
        if f"`{v.name}`" not in text
    )
    assert not missing, f"docs/data.md does not describe {missing}"


# --- packaging habits ----------------------------------------------------------------------------

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_one_version_source():
    import reachset

    version = PYPROJECT["project"]["version"]
    assert importlib.metadata.version("reachset") == version
    assert reachset.__version__ == version
    version_literal = re.compile(r"__version__\s*=\s*['\"]" + re.escape(version))
    assert not [m for m, p in MODULES.items() if version_literal.search(p.read_text("utf-8"))]


def test_spdx_license_and_license_file():
    assert PYPROJECT["project"]["license"] == "MIT"  # an SPDX expression, not a table
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "reachset developers" in text
    requires = PYPROJECT["build-system"]["requires"]
    assert any(re.fullmatch(r"setuptools>=(7[7-9]|[89]\d|\d{3,})(\.\d+)*", r) for r in requires)


def test_ruff_rules():
    lint = PYPROJECT["tool"]["ruff"]["lint"]
    assert set(lint["select"]) >= {"E", "F", "I", "B", "UP"}
    assert PYPROJECT["tool"]["ruff"]["line-length"] == 100
