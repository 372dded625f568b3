"""The public signatures annotated with a bare ``Any`` (``Any`` or ``Any | None``, not ``dict[str, Any]``).

Public: the functions a module's ``__all__`` names, the public methods (and ``__init__``) of the classes it
names, and those classes' annotated fields.  Run from the project root::

    python tools/any_signatures.py          # one line per signature: module, name, the parameters
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path("src/lstmac")


def _bare_any(node: ast.expr | None) -> bool:
    if node is None:
        return False
    if isinstance(node, ast.Name):
        return node.id == "Any"
    if isinstance(node, ast.Constant):
        return node.value == "Any"
    if isinstance(node, ast.BinOp):  # Any | None
        return _bare_any(node.left) or _bare_any(node.right)
    return False


def _exported(tree: ast.Module) -> set[str]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            if isinstance(node.value, (ast.List, ast.Tuple)):
                return {e.value for e in node.value.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return set()


def _function(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> list[str]:
    a = fn.args
    params = [
        *a.posonlyargs,
        *a.args,
        *a.kwonlyargs,
        *([a.vararg] if a.vararg else []),
        *([a.kwarg] if a.kwarg else []),
    ]
    bad = [p.arg for p in params if p.arg not in ("self", "cls") and _bare_any(p.annotation)]
    return [*bad, "->"] if _bare_any(fn.returns) else bad


def scan(root: Path = ROOT) -> list[tuple[str, str, list[str]]]:
    """``(module, name, the parameters annotated Any; "->" for the return)`` per public signature."""
    hits = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if any(part.startswith("_") and part != "__init__.py" for part in rel.parts):
            continue  # private modules
        tree = ast.parse(path.read_text())
        names = _exported(tree)
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name in names:
                if bad := _function(node):
                    hits.append((str(rel), node.name, bad))
            elif isinstance(node, ast.ClassDef) and node.name in names:
                for sub in node.body:
                    public = not sub.name.startswith("_") or sub.name == "__init__" if hasattr(sub, "name") else False
                    if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)) and public:
                        if bad := _function(sub):
                            hits.append((str(rel), f"{node.name}.{sub.name}", bad))
                fields = [
                    s.target.id
                    for s in node.body
                    if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name) and _bare_any(s.annotation)
                ]
                if fields:
                    hits.append((str(rel), f"{node.name} (fields)", fields))
    return hits


if __name__ == "__main__":
    found = scan()
    for module, name, params in found:
        print(f"{module}  {name}  {', '.join(params)}")
    print(f"{len(found)} signatures, {sum(len(p) for _, _, p in found)} annotations", file=sys.stderr)
