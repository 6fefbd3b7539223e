"""The Python source files each stage's command imports, for the Makefile's dependencies.

`python3 pipeline/stagedeps.py STAGE` prints, space-separated and relative to the repository root,
every project file that STAGE's command can import: the closure of the `import` statements
(module level and inside functions) of the stage's entry modules, within the project's packages.
So touching any file a stage runs reruns that stage (and, through the DAG, every stage after it),
and no list is kept by hand. Standard library only: the Makefile runs it before `make setup` too.

A stage's entry is its `python -m` module and its sub-command's function in the command line:
the command lines are read for their top-level imports and that one function's, since their
other functions import the other stages lazily (`pipeline.cli` serves two stages).
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "render")
# stage: (its `python -m` module, its sub-command's function "module:function")
STAGES: dict[str, tuple[str, str]] = {
    "simulate": ("pipeline.__main__", "pipeline.cli:_simulate"),
    "texture": ("pipeline.__main__", "pipeline.cli:_texture"),
    "render": ("render.__main__", "render.cli:_frame"),
}
# Modules read for their top-level imports only: their function-level imports start other stages.
SHALLOW = ("pipeline.cli", "render.cli", "farm.cli")


def module_file(name: str) -> Path | None:
    """The source file of project module `name` (a package's __init__.py), or None."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def _imports(name: str, path: Path, shallow: bool, function: str | None = None) -> set[str]:
    """Project modules imported by module `name` at `path` (top level only when `shallow`; with
    `function`, only those inside that top-level function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    if function is not None:
        defs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == function]
        if not defs:
            raise SystemExit(f"stagedeps: {name} has no function {function}")
        nodes = list(ast.walk(defs[0]))
    else:
        nodes = tree.body if shallow else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return {m for m in found if module_file(m) is not None}


def stage_files(stage: str) -> list[Path]:
    """Every project source file that `stage`'s command can import, sorted."""
    main_module, entry = STAGES[stage]
    module, function = entry.split(":")
    todo = [main_module, module, *_imports(module, module_file(module), True, function)]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # parent packages run first
        path = module_file(name)
        if path is not None:
            todo.extend(_imports(name, path, shallow=name in SHALLOW))
    return sorted({module_file(m) for m in seen if module_file(m) is not None})


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] not in STAGES:
        print(f"usage: python3 pipeline/stagedeps.py {{{','.join(STAGES)}}}", file=sys.stderr)
        return 2
    print(" ".join(str(p.relative_to(ROOT)) for p in stage_files(argv[0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
