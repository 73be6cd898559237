"""The layering of ARCHITECTURE.md, read from the source: core/ imports numpy and the standard
library only, drivers/ nothing of app/ (imports inside functions included), and no two modules
import each other where one of them does so at module level (the other's import inside a function
hides the cycle until it runs; a `python -m` entry point handing over to the command line is none)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("core", "drivers", "app")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["toolpuppet", *parts])


def imports(path: Path, top_level_only: bool = False) -> set[str]:
    """The toolpuppet modules `path` imports, anywhere in it (or at module level only), resolved to
    module names."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    main = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    skip = {id(n) for block in main for n in ast.walk(block)}      # `python -m` entry points
    out = set()
    for node in (tree.body if top_level_only else ast.walk(tree)):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("toolpuppet")}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("toolpuppet"):
                out.add(target)
                out |= {f"{target}.{a.name}" for a in node.names}      # `from pkg import module`
    return out


def graph(top_level_only: bool = False) -> dict[str, set[str]]:
    """Module → the project modules it imports (packages' __init__ left out: a package and its
    modules may import each other by design)."""
    files = [p for layer in LAYERS for p in (ROOT / layer).rglob("*.py") if p.name != "__init__.py"]
    names = {module_name(p) for p in files}
    return {module_name(p): {m for m in imports(p, top_level_only) if m in names} - {module_name(p)} for p in files}


def test_core_and_drivers_do_not_reach_up():
    for mod, deps in graph().items():
        layer = mod.split(".")[1]
        above = LAYERS[LAYERS.index(layer) + 1:]
        bad = sorted(d for d in deps if d.split(".")[1] in above)
        assert not bad, f"{mod} imports {bad} ({layer}/ must not import {', '.join(above)}/)"


def test_no_import_cycles():
    # a pair that imports each other with at least one import at module level (the other may hide
    # inside a function); two imports both inside functions are a deliberate hand-over, left alone
    g, top = graph(), graph(top_level_only=True)
    cycles = []
    for a, deps in g.items():
        for b in deps:
            if a in g.get(b, ()) and a < b and (b in top[a] or a in top[b]):
                cycles.append((a, b))
    assert not cycles, f"modules importing each other: {cycles}"


def test_core_imports_numpy_and_the_standard_library_only():
    import sys
    for p in (ROOT / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and not node.level else []
            for n in names:
                top = n.split(".")[0]
                assert top in sys.stdlib_module_names or top in ("numpy", "toolpuppet"), f"{p.name} imports {n}"
