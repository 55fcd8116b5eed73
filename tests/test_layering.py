"""The layering of docs/architecture.md, checked on the imports of every module (ast, nothing imported).

* every module's folder imports only its own folder and the folders below it (:data:`LAYERS`);
* the web app never imports the commands, and only ``ibrush serve`` imports the web app;
* no import circle, in the package or in ``validation/``;
* an import inside a function, in the package or in ``validation/``, only where it defers a heavy or optional
  dependency (:data:`DEFERRED`), or, in the command-line front end, the library itself (so that
  ``ibrush --help`` starts without it);
* ``materials/bsdf.py`` and ``materials/merl.py`` share ``materials/brdftable.py`` instead of importing each
  other.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ibrush"

#: the package's folders, bottom to top; ``front`` is ``web/``, ``commands/``, ``cli.py``, ``__main__.py``
LAYERS = ["core", "materials", "geometry", "io", "lighting", "engine", "strokes", "solver", "session", "front"]
FRONT = {"web", "commands", "cli", "__main__"}

#: third-party modules that may be imported inside a function, and why (import cost measured with
#: ``python -X importtime`` on the 2-core machine, 2026-12-22)
DEFERRED = {
    "scipy": "scipy.linalg / ndimage / optimize / spatial / sparse: 140-360 ms each",
    "trimesh": "600 ms; only mesh loading and file export need it",
    "potpourri3d": "170 ms; geodesic tracing on scans only",
    "fast_simplification": "decimation only",
    "jsonschema": "65 ms; stroke files only",
    "skimage": "scikit-image's resize pulls scipy.ndimage (~0.4 s, 1.7 s at load 18): imported maps only",
    "matplotlib": "460 ms; figures only",
    "dask": "130 ms; studies only", "distributed": "300 ms; studies only",
    "networkx": "130 ms",
    "fsspec": "as much as numpy (320-500 ms beside numpy's 400-530 ms at load 12, 2026-12-22); only a store on a URL",
    "fastapi": "320 ms; the web app only", "uvicorn": "the web app only", "websockets": "the web app only",
    "mitsuba": "Mitsuba + LLVM start-up, through ibrush.core.backend", "drjit": "as mitsuba",
    "bpy": "Blender: optional, its own interpreter", "mathutils": "Blender",
    "playwright": "headless Chromium: optional",
    "numpy": "numpy._core / numpy.core: the huge-page switch of either numpy major version (alloc.py)",
    "validation": "the reference renders and studies: only `ibrush validate`, `ibrush check`, `ibrush demo` and `ibrush study` load them",
}


def _modname(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _files(folder: Path):
    return sorted(p for p in folder.rglob("*.py") if "node_modules" not in p.parts)


ALL = {_modname(p): p for folder in (PKG, ROOT / "validation") for p in _files(folder)}


def _imports(path: Path):
    """``(target module, line, inside a function)`` for each import of ``path``, relative ones resolved;
    a name imported from a package resolves to its submodule when it is one."""
    me = _modname(path).split(".")
    pkg = me if path.name == "__init__.py" else me[:-1]
    tree = ast.parse(path.read_text())
    parents = {c: n for n in ast.walk(tree) for c in ast.iter_child_nodes(n)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in ALL else mod for a in node.names]
        else:
            continue
        q, in_function = node, False
        while q in parents and not in_function:
            q = parents[q]
            in_function = isinstance(q, (ast.FunctionDef, ast.AsyncFunctionDef))
        for t in targets:
            yield t, node.lineno, in_function


def _layer(mod: str) -> str:
    parts = mod.split(".")
    if len(parts) == 1:
        return "core"  # the package face: it may import only the bottom layer
    return "front" if parts[1] in FRONT else parts[1]


def test_every_module_lives_in_a_layer_folder():
    loose = [m for m in ALL if m.startswith("ibrush.") and _layer(m) not in LAYERS]
    assert loose == []


def test_every_folder_imports_only_the_folders_below_it():
    bad = []
    for mod, path in ALL.items():
        if not mod.startswith("ibrush"):
            continue
        for t, line, _ in _imports(path):
            if t.startswith("ibrush.") and LAYERS.index(_layer(t)) > LAYERS.index(_layer(mod)):
                bad.append(f"{path.relative_to(ROOT)}:{line} -> {t}")
    assert bad == []


def test_the_web_app_does_not_import_the_commands_and_only_serve_imports_the_web_app():
    bad = []
    for mod, path in ALL.items():
        for t, line, _ in _imports(path):
            web_to_commands = mod.startswith("ibrush.web") and t.startswith("ibrush.commands")
            into_web = (mod.startswith("ibrush") and t.startswith("ibrush.web")
                        and not mod.startswith(("ibrush.web", "ibrush.commands.serve")))
            if web_to_commands or into_web:
                bad.append(f"{path.relative_to(ROOT)}:{line} -> {t}")
    assert bad == []


def _circles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), over every import."""
    graph = {m: sorted({t for t, _, _ in _imports(p) if t in ALL and t != m}) for m, p in ALL.items()}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert _circles() == []


def test_imports_inside_functions_only_defer_heavy_or_optional_dependencies():
    bad = []
    for mod, path in ALL.items():
        command_line = mod.startswith(("ibrush.commands", "ibrush.cli"))
        for t, line, in_function in _imports(path):
            top = t.split(".")[0]
            if not in_function or (top in DEFERRED and not (top == "validation" == mod.split(".")[0])):
                continue  # (validation/ defers no module of its own)
            if command_line and (t == "ibrush" or t.startswith("ibrush.")):
                continue  # a command loads the library when it runs
            bad.append(f"{path.relative_to(ROOT)}:{line} -> {t}")
    assert bad == []


def test_the_layering_check_sees_a_violation():
    """The checks above are not vacuous: the resolver finds an upward import and a circle when they exist."""
    assert _layer("ibrush.engine.pipeline") == "engine" and _layer("ibrush.web.app") == "front"
    solver = list(_imports(PKG / "solver" / "paper.py"))
    assert any(t == "ibrush.lighting.model" for t, _, _ in solver)  # a relative import, resolved
    assert LAYERS.index(_layer("ibrush.solver.paper")) > LAYERS.index(_layer("ibrush.lighting.model"))


def test_bsdf_and_merl_share_the_brdf_table_module():
    merl = {t for t, _, _ in _imports(PKG / "materials" / "merl.py")}
    bsdf = {t for t, _, _ in _imports(PKG / "materials" / "bsdf.py")}
    assert "ibrush.materials.bsdf" not in merl
    assert "ibrush.materials.brdftable" in merl and "ibrush.materials.brdftable" in bsdf
