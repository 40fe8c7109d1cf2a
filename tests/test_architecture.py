"""The code's structure, read from the source with `ast` (nothing of warpfib is imported):
warpfib's modules import one another without a circle, and every Warp kernel takes at most
MAX_KERNEL_PARAMETERS parameters (related arrays travel as one struct)."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_KERNEL_PARAMETERS = 8


def _sources():
    """Module name -> (path, is a package) for warpfib and kernels/, installed as
    warpfib.kernels (pyproject.toml); warpfib/kernels, a link to kernels/, is not read twice."""
    modules = {}
    for prefix, folder in (("warpfib", ROOT / "warpfib"), ("warpfib.kernels", ROOT / "kernels")):
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            if prefix == "warpfib" and parts[0] == "kernels":
                continue
            package = parts[-1] == "__init__"
            name = ".".join((prefix, *(parts[:-1] if package else parts)))
            modules[name] = (path, package)
    return modules


def _imported(tree, name, package, modules):
    """The warpfib modules a module's source imports anywhere (functions included), relative
    imports resolved; `from a import b` imports a.b where that is a module, else a."""
    here = name if package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        found.update(target for target in targets if target in modules and target != name)
    return found


def import_graph():
    modules = _sources()
    return {
        name: _imported(ast.parse(path.read_text(), str(path)), name, package, modules)
        for name, (path, package) in modules.items()
    }


def cycles(graph):
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for after in sorted(graph[node]):
            if after not in index:
                visit(after)
                low[node] = min(low[node], low[after])
            elif after in on_stack:
                low[node] = min(low[node], index[after])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def _is_kernel_decorator(decorator):
    target = decorator.func if isinstance(decorator, ast.Call) else decorator
    return isinstance(target, ast.Attribute) and target.attr == "kernel" and getattr(target.value, "id", "") == "wp"


def kernel_parameters():
    """(file, kernel, parameter count) for every function decorated with wp.kernel, those made
    inside factory functions included."""
    found = []
    for path, _ in _sources().values():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef) and any(map(_is_kernel_decorator, node.decorator_list)):
                arguments = node.args
                count = len(arguments.posonlyargs) + len(arguments.args) + len(arguments.kwonlyargs)
                found.append((str(path.relative_to(ROOT)), node.name, count))
    return found


def test_the_graph_sees_imports_in_functions_and_relative_imports():
    """The reader finds what the cycle check relies on: an import inside a function, a relative
    import, and kernels/ under its installed name."""
    graph = import_graph()
    assert "warpfib.kernels.lattice" in graph
    assert "warpfib.io.usd" in graph["warpfib.run"]  # imported inside a function only
    source = "from . import tables\nfrom ..io import atomic\n"
    modules = _sources()
    assert _imported(ast.parse(source), "warpfib.scene.model", False, modules) == {
        "warpfib.scene.tables",
        "warpfib.io.atomic",
    }
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    found = cycles(import_graph())
    assert not found, "import cycles among warpfib's modules:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_kernels_take_few_parameters():
    found = kernel_parameters()
    assert len(found) > 30  # the reader sees the kernels, factories' included
    wide = [
        f"{path}: {kernel} takes {count} parameters" for path, kernel, count in found if count > MAX_KERNEL_PARAMETERS
    ]
    assert not wide, f"kernels with more than {MAX_KERNEL_PARAMETERS} parameters:\n" + "\n".join(wide)
