"""The tree's layout is part of the design: rooms, layers that only point down, small files.

An AST walk over every module of ``mfdi_core`` and ``mfdi_ros`` collects each import statement
(module level, inside functions and under ``if TYPE_CHECKING`` alike: a lazy import still makes
the two modules depend on each other) and resolves it to a module of the tree; Tarjan's
algorithm then looks for strongly connected components of more than one module (or a module
importing itself).

The layer order (docs/contracts.md §6), lowest first; a module may import its own layer's
modules and any layer below, never one above:

0. the root helpers: ``mfdi_core`` itself, ``parallel``, ``progress``, ``sampling``,
   ``interfaces``;
1. ``mfdi_core.ema`` and ``mfdi_core.bayes`` — side by side and independent (neither imports
   the other);
2. ``mfdi_core.compression``;
3. ``mfdi_core.fdi``;
4. ``mfdi_core.bags``;
5. the CLI glue of the core: ``mfdi_core.cli`` and every ``mfdi_core.<room>.commands`` — the
   argparse front of each room sits at the top, above all rooms, because a command composes
   rooms (``diagnose --bag`` reads a bag and runs the Diagnoser); no room imports a
   ``commands`` module;
6. ``mfdi_ros`` — the rclpy nodes and their command glue, which may import the CLI glue to add
   its commands. ``mfdi_core`` never imports ``mfdi_ros``, ``rclpy`` or ``mfdi_msgs``.

File and function sizes: no module of ``mfdi_core``/``mfdi_ros`` over 500 lines except the numba
kernels (``mfdi_core/ema/kernels.py``); no function over 100 lines except the functions compiled
by numba (decorated ``@njit``/``@jit``, bare or called, by name or as ``numba.``/``nb.``
attribute). Documents: no reference to a file outside the repository (the design and spec files
the project started from) in the code, ``docs/`` or the README — each cites ``docs/*.md``.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mfdi_core", "mfdi_ros")


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The tree module ``name`` refers to (longest prefix that is one), or None."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in mods:
            return candidate
        parts.pop()
    return None


def import_graph() -> dict[str, set[str]]:
    """module -> set of tree modules it imports (``from a import b`` counts ``a.b`` if a module)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg_parts = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg_parts = pkg_parts[: len(pkg_parts) - (node.level - 1)]
                    base = ".".join(pkg_parts + ([base] if base else []))
                targets = [f"{base}.{a.name}" for a in node.names]
            for target in targets:
                dep = _resolve(target, mods)
                if dep is not None and dep != mod:
                    graph[mod].add(dep)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan 1972)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_cycles(graph) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_graph_sees_lazy_and_from_imports():
    graph = import_graph()
    # cli imports the command modules by name at run time, but mfdi_core.fdi.commands imports
    # the campaign module inside a function: the walk must see it.
    assert "mfdi_core.fdi.campaign" in graph["mfdi_core.fdi.commands"]
    assert "mfdi_core.ema.faults" in graph["mfdi_core.fdi.diagnoser"]


def test_no_import_cycles():
    cycles = import_cycles(import_graph())
    assert cycles == [], f"import cycles: {cycles}"


def test_mfdi_core_root_is_small():
    loose = sorted(p.name for p in (ROOT / "mfdi_core").glob("*.py"))
    assert len(loose) <= 6, f"mfdi_core/ holds {len(loose)} modules directly: {loose}"


# -- the layer order ---------------------------------------------------------------------------
ROOT_HELPERS = ("mfdi_core", "mfdi_core.parallel", "mfdi_core.progress", "mfdi_core.sampling",
                "mfdi_core.interfaces")
#: rank of each room; rooms of one rank may not import each other (rank 1: ema | bayes)
ROOM_RANKS = {"root": 0, "ema": 1, "bayes": 1, "compression": 2, "fdi": 3, "bags": 4, "cli": 5,
              "mfdi_ros": 6}


def layer_of(module: str) -> str:
    """The room of a tree module: root, ema, bayes, compression, fdi, bags, cli or mfdi_ros."""
    parts = module.split(".")
    if parts[0] == "mfdi_ros":
        return "mfdi_ros"
    if module == "mfdi_core.cli" or (len(parts) >= 3 and parts[2] == "commands"):
        return "cli"
    if module in ROOT_HELPERS:
        return "root"
    if parts[0] == "mfdi_core" and len(parts) >= 2 and parts[1] in ROOM_RANKS:
        return parts[1]
    raise AssertionError(f"{module}: a module outside the known layers (add it to the order)")


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import that points up the layers or sideways between two rooms of one rank."""
    bad = []
    for mod in sorted(graph):
        src = layer_of(mod)
        for dep in sorted(graph[mod]):
            dst = layer_of(dep)
            if src == dst:
                continue
            if ROOM_RANKS[dst] > ROOM_RANKS[src]:
                bad.append(f"{mod} ({src}) imports {dep} ({dst}): upward")
            elif ROOM_RANKS[dst] == ROOM_RANKS[src]:
                bad.append(f"{mod} ({src}) imports {dep} ({dst}): sideways between rooms "
                           "of one layer")
    return bad


def test_layer_checker_flags_a_planted_upward_and_sideways_import():
    graph = {"mfdi_core.sampling": {"mfdi_core.ema.faults"},
             "mfdi_core.ema.faults": {"mfdi_core.bayes.loop"},
             "mfdi_core.bayes.loop": {"mfdi_core.sampling"},
             "mfdi_core.fdi.baseline": {"mfdi_core.bags.stream", "mfdi_core.compression"},
             "mfdi_core.bags.stream": {"mfdi_core.bags.commands"},
             "mfdi_core.bags.commands": {"mfdi_core.fdi.baseline"},
             "mfdi_core.compression": set(), "mfdi_core.cli": set(),
             "mfdi_ros.diagnosis": {"mfdi_core.cli"}}
    assert layer_violations(graph) == [
        "mfdi_core.bags.stream (bags) imports mfdi_core.bags.commands (cli): upward",
        "mfdi_core.ema.faults (ema) imports mfdi_core.bayes.loop (bayes): sideways between "
        "rooms of one layer",
        "mfdi_core.fdi.baseline (fdi) imports mfdi_core.bags.stream (bags): upward",
        "mfdi_core.sampling (root) imports mfdi_core.ema.faults (ema): upward",
    ]
    # the order is a stronger rule than "no cycles": an acyclic upward import still fails
    acyclic = {"mfdi_core.fdi.baseline": {"mfdi_core.bags.stream"}, "mfdi_core.bags.stream": set()}
    assert import_cycles(acyclic) == [] and len(layer_violations(acyclic)) == 1
    assert layer_of("mfdi_core.compression.commands") == "cli"
    assert layer_of("mfdi_core") == "root"


def test_imports_point_down_the_layers():
    bad = layer_violations(import_graph())
    assert bad == [], "imports against the layer order:\n" + "\n".join(bad)


def test_mfdi_core_imports_no_ros_package():
    bad = []
    for path in sorted((ROOT / "mfdi_core").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and
                     not node.level else [])
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} imports {n}" for n in names
                    if n.split(".")[0] in ("rclpy", "mfdi_msgs", "mfdi_ros")]
    assert bad == [], "\n".join(bad)


# -- sizes -----------------------------------------------------------------------------------
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 100
LONG_FILES_ALLOWED = {"mfdi_core/ema/kernels.py"}
NUMBA_DECORATORS = {"njit", "jit"}


def _sources() -> list[Path]:
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def long_files(limit: int = MAX_FILE_LINES) -> list[str]:
    out = []
    for path in _sources():
        rel = path.relative_to(ROOT).as_posix()
        n = len(path.read_text().splitlines())
        if n > limit and rel not in LONG_FILES_ALLOWED:
            out.append(f"{rel}: {n} lines")
    return out


def is_numba_compiled(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """Decorated ``@njit``, ``@jit``, ``@numba.njit(...)``, ``@nb.jit(...)`` and the like."""
    for dec in fn.decorator_list:
        target = dec.func if isinstance(dec, ast.Call) else dec
        name = (target.id if isinstance(target, ast.Name)
                else target.attr if isinstance(target, ast.Attribute) else "")
        if name in NUMBA_DECORATORS:
            return True
    return False


def long_functions(source: str, filename: str, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """Functions (methods and nested ones too) of more than ``limit`` lines, def to last line."""
    out = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not is_numba_compiled(node):
            n = node.end_lineno - node.lineno + 1
            if n > limit:
                out.append(f"{filename}:{node.lineno} {node.name}(): {n} lines")
    return out


def test_size_checkers_see_planted_offenders():
    def body(indent: int) -> str:
        return "\n".join(" " * indent + f"x{i} = {i}" for i in range(101))

    src = (f"import numba\nfrom numba import njit\n\n@njit(cache=True)\ndef k():\n{body(4)}\n\n"
           f"@numba.jit\ndef j():\n{body(4)}\n\nclass C:\n    def m(self):\n{body(8)}\n\n"
           f"def f():\n    def inner():\n{body(8)}\n    return inner\n")
    found = long_functions(src, "planted.py")
    assert sorted(f.split(" ")[1] for f in found) == ["f():", "inner():", "m():"], found
    assert all(f.startswith("planted.py:") for f in found)
    assert long_functions("def g():\n    return 1\n", "short.py") == []


def test_no_file_over_500_lines():
    bad = long_files()
    assert bad == [], f"files over {MAX_FILE_LINES} lines:\n" + "\n".join(bad)


def test_no_function_over_100_lines_except_numba_kernels():
    bad = []
    for path in _sources():
        bad += long_functions(path.read_text(), path.relative_to(ROOT).as_posix())
    assert bad == [], f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(bad)


# -- references to documents outside the repository ------------------------------------------
#: the spec and design files the project started from, and the folder that held them
OUTSIDE_REFERENCE = re.compile(
    r"spec/|DESIGN\.md|shared/|\bspecs?\s+`{0,2}\w+\.md|\bspecs?\s+§|\bspec\s+(?:ema|mfbo|"
    r"compression|identifiability|ros_interfaces|ros2_platform)\b")


def outside_references(text: str, name: str) -> list[str]:
    return [f"{name}:{i}: {line.strip()[:100]}" for i, line in enumerate(text.splitlines(), 1)
            if OUTSIDE_REFERENCE.search(line)]


def _documented_files() -> list[Path]:
    files = [p for p in _sources()]
    files += sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
    return files


def test_reference_checker_sees_the_forms_of_a_spec_citation():
    for line in ("see spec/mfbo.md §1.2", "DESIGN.md contract 1", "(spec ``ema_models.md`` §5)",
                 "spec mfbo.md §4", "platform spec §4.4", "(spec §3.6 item 3)",
                 "../shared/bench"):
        assert outside_references(line, "x"), line
    for line in ("docs/mfbo.md §1.2", "QosSpec(depth=1)", "for spec in graph.nodes:",
                 "docs/contracts.md §1", "inspect the specimen"):
        assert not outside_references(line, "x"), line


def test_documents_cite_only_files_in_the_repository():
    bad = []
    for path in _documented_files():
        bad += outside_references(path.read_text(), path.relative_to(ROOT).as_posix())
    assert bad == [], "references to files outside the repository:\n" + "\n".join(bad)


def test_cited_documents_and_sections_exist():
    """Every ``docs/<name>.md §N`` cited in the code, docs or README names a document of the
    repository and a section heading it has."""
    cite = re.compile(r"docs/(\w+)\.md(?:``|`)?\s*§\s*([0-9A-Z][0-9.]*[0-9A-Z]?)")
    headings: dict[str, set[str]] = {}
    for doc in (ROOT / "docs").glob("*.md"):
        secs = set()
        for line in doc.read_text().splitlines():
            m = re.match(r"#+\s+(?:§\s*)?([0-9A-Z][0-9.]*[0-9A-Z]?)[.\s–]", line + " ")
            if m:
                secs.add(m.group(1).rstrip("."))
        headings[doc.stem] = secs
    bad = []
    for path in _documented_files():
        for i, line in enumerate(path.read_text().splitlines(), 1):
            for name, sec in cite.findall(line):
                sec = sec.rstrip(".")
                if name not in headings:
                    bad.append(f"{path.relative_to(ROOT)}:{i}: docs/{name}.md does not exist")
                elif sec not in headings[name]:
                    bad.append(f"{path.relative_to(ROOT)}:{i}: docs/{name}.md has no §{sec}")
    assert bad == [], "\n".join(bad)
