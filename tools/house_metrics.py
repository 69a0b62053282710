"""The house rules of the layout (docs/architecture.md), measured from the source:

    python tools/house_metrics.py [REPO]

prints the modules at core/'s top level, the import circles, the upward imports (core <- addon
<- operators, panels <- registration, cli), the imports of another module's private names, the
lines that spell an analysis path outside core/footage/take_paths.py, core/ modules importing
bpy, the largest files and the operators' mean length. tests/core/front_doors/test_layout.py
holds the rules."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

PACKAGE = "chutescope"
LAYER = {"core": 0, "addon": 1, "operators": 2, "panels": 2, "registration": 3, "cli": 4, "scripts": 5}
ANALYSIS_PATH = re.compile(r"""["']analysis["']|analysis_dir\s*/\s*["']|["']analysis/""")


def source_files(repo: Path) -> list[Path]:
    """The package's own Python files (tests and tools left out)."""
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=repo, capture_output=True, text=True, check=True).stdout
    return [repo / f for f in out.split() if not f.startswith(("tests/", "tools/"))]


def module_name(repo: Path, path: Path) -> str:
    parts = list(path.relative_to(repo).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([PACKAGE, *parts])


def _package_of(repo: Path, path: Path) -> str:
    name = module_name(repo, path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _resolve(level: int, module: str | None, package: str) -> str:
    base = package.split(".")
    if level > 1:
        base = base[:-(level - 1)]
    return ".".join(base + ([module] if module else []))


def import_graph(repo: Path) -> tuple[dict, list[str], list[str], list[str]]:
    """(graph module -> modules it imports, upward imports, private-name imports, core modules
    importing bpy)."""
    files = source_files(repo)
    modules = {module_name(repo, f) for f in files}
    graph, upward, private, bpy_in_core = defaultdict(set), [], [], []
    for f in files:
        me = module_name(repo, f)
        layer = me.split(".")[1] if "." in me else ""
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
                if me.startswith(f"{PACKAGE}.core") and any(t.split(".")[0] == "bpy" for t in targets):
                    bpy_in_core.append(f"{f.relative_to(repo)}:{node.lineno}")
                continue
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _resolve(node.level, node.module, _package_of(repo, f)) if node.level else node.module or ""
            if target.split(".")[0] == "bpy" and me.startswith(f"{PACKAGE}.core"):
                bpy_in_core.append(f"{f.relative_to(repo)}:{node.lineno}")
            if not target.startswith(PACKAGE):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                imported = sub if sub in modules else target
                if imported != me and imported in modules:
                    graph[me].add(imported)
                if sub not in modules and alias.name.startswith("_") and not alias.name.startswith("__") \
                        and target != me:
                    private.append(f"{f.relative_to(repo)}:{node.lineno} {target}.{alias.name}")
            to_layer = target.split(".")[1] if "." in target else ""
            if me != PACKAGE and (target == PACKAGE or LAYER.get(to_layer, -1) > LAYER.get(layer, 99)):
                upward.append(f"{f.relative_to(repo)}:{node.lineno} -> {target}")
    return graph, upward, private, bpy_in_core


def import_circles(graph: dict) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, circles, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
                circles.append(sorted(component))

    for v in list(graph):
        if v not in index:
            visit(v)
    return circles


def analysis_path_lines(repo: Path) -> list[str]:
    """Code lines (not comments) that spell a path under TAKE/analysis/ outside take_paths.py."""
    out = []
    for f in source_files(repo):
        if f.name == "take_paths.py":
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if not line.strip().startswith("#") and ANALYSIS_PATH.search(line):
                out.append(f"{f.relative_to(repo)}:{i}: {line.strip()}")
    return out


def main(argv: list[str]) -> int:
    repo = Path(argv[0] if argv else Path(__file__).resolve().parents[1]).resolve()
    graph, upward, private, bpy_in_core = import_graph(repo)
    sizes = sorted(((len(f.read_text().splitlines()), str(f.relative_to(repo))) for f in source_files(repo)),
                   reverse=True)
    operators = [len(f.read_text().splitlines()) for f in (repo / "operators").glob("*.py") if f.name != "__init__.py"]
    rows = [("modules at core/ top level", len([f for f in (repo / "core").glob("*.py") if f.name != "__init__.py"])),
            ("import circles", len(import_circles(graph))), ("upward imports", len(upward)),
            ("private-name imports", len(private)), ("core/ modules importing bpy", len(bpy_in_core)),
            ("code lines spelling an analysis path (messages included)", len(analysis_path_lines(repo))),
            ("largest file", f"{sizes[0][1]} ({sizes[0][0]} lines)"),
            ("operators: modules, mean lines, largest", f"{len(operators)}, {sum(operators) / len(operators):.0f}, "
                                                        f"{max(operators)}")]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    for line in upward + private + bpy_in_core:
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
