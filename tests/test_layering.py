"""The layering of docs/architecture.md, checked on the imports of the package (ast, no import):
the library never imports the web app or the commands, the web app never imports the commands,
and materials.py / merl.py share ibrush/brdftable.py instead of importing each other."""
import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "ibrush"


def _imports(path: Path) -> set[str]:
    """Absolute module names ``path`` imports (relative imports resolved inside ``ibrush``)."""
    rel = path.relative_to(PKG.parent).with_suffix("")
    pkg = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _modules(sub=""):
    return [p for p in (PKG / sub).rglob("*.py") if "node_modules" not in p.parts]


def test_the_web_app_does_not_import_the_commands():
    bad = {str(p.relative_to(PKG)): sorted(m for m in _imports(p) if m.startswith("ibrush.commands"))
           for p in _modules("web")}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_library_imports_neither_the_web_app_nor_the_commands():
    bad = {}
    for p in _modules():
        r = p.relative_to(PKG).parts
        if r[0] in ("web", "commands") or r[0] in ("cli.py", "__main__.py"):
            continue
        hits = sorted(m for m in _imports(p) if m.startswith(("ibrush.web", "ibrush.commands")))
        if hits:
            bad[str(p.relative_to(PKG))] = hits
    assert bad == {}


def test_materials_and_merl_share_the_brdf_table_module():
    merl = _imports(PKG / "merl.py")
    assert not any(m.startswith("ibrush.materials") for m in merl)
    assert any(m.startswith("ibrush.brdftable") for m in merl)
    assert any(m.startswith("ibrush.brdftable") for m in _imports(PKG / "materials.py"))
