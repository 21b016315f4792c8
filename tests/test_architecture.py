"""The layering docs/architecture.md draws, checked on the source: imports point one way
(cli -> train/analysis -> models/policy/sim/demos -> render -> ingest/store -> base), no import cycle, no private name
imported across modules."""

import ast
import collections
from pathlib import Path

import mov3d

ROOT = Path(mov3d.__file__).parent
#: top to bottom; a module may import its own layer and the layers below it
LAYERS = [
    ("cli", ("mov3d.cli", "mov3d.terminal", "mov3d.docs_cli", "mov3d.__main__")),
    ("train/analysis", ("mov3d.build", "mov3d.train", "mov3d.analysis")),
    ("models/policy/sim/demos", ("mov3d.models", "mov3d.policy", "mov3d.sim", "mov3d.demos")),
    ("render", ("mov3d.render", "mov3d.stats", "mov3d.shards")),
    ("ingest/store", ("mov3d.ingest", "mov3d.fetch", "mov3d.store")),
    ("base", ("mov3d.config", "mov3d.geometry", "mov3d.errors", "mov3d.progress", "mov3d.executor", "mov3d.client")),
]


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(mods: dict[str, Path]) -> dict[str, set[tuple[str, str | None]]]:
    """module -> {(imported module, imported name or None)}, function-level imports included."""
    edges = collections.defaultdict(set)
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mov3d":
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    edges[m].add((sub, None) if sub in mods else (node.module, a.name))
            elif isinstance(node, ast.Import):
                edges[m].update((a.name, None) for a in node.names if a.name.split(".")[0] == "mov3d")
    return edges


def _layer(m: str) -> int:
    for i, (_, prefixes) in enumerate(LAYERS):
        if any(m == p or m.startswith(p + ".") for p in prefixes):
            return i
    return len(LAYERS)  # mov3d itself, mov3d.pipelines, mov3d.manifests: data and the version


def test_imports_point_one_way():
    mods = _modules()
    up = [f"{m} ({LAYERS[_layer(m)][0]}) imports {t} ({LAYERS[_layer(t)][0] if _layer(t) < len(LAYERS) else 'base'})"
          for m, ts in _imports(mods).items() for t, _ in ts if _layer(t) < _layer(m)]
    assert up == []
    assert {m for m in mods if _layer(m) == len(LAYERS)} <= {"mov3d", "mov3d.pipelines", "mov3d.manifests"}


def test_no_import_cycle():
    mods = _modules()
    graph = {m: {t for t, _ in ts if t in mods and t != m} for m, ts in _imports(mods).items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append(path[path.index(t):] + [t])
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    # a package __init__ re-exporting its submodules is not a cycle of concepts
    real = [c for c in cycles if not any(a.startswith(b + ".") or b.startswith(a + ".") for a, b in zip(c, c[1:]))]
    assert real == []


def test_no_private_name_is_imported_across_modules():
    bad = [f"{m}: from {t} import {name}" for m, ts in _imports(_modules()).items() for t, name in ts
           if name and name.startswith("_") and not name.startswith("__") and t != m]
    assert bad == []


def test_the_cli_stays_thin():
    """mov3d/cli.py holds the commands only: each command's body (after its docstring) parses what its options
    mean and calls one library function, at most 12 lines; the shared frame (app, options, consoles, error guard,
    progress) is mov3d.terminal. (Issue 22 capped the file at 450 lines; the robot commands of issue 24 made the
    option declarations, not the logic, longer, so the cap is now per command body.)"""
    import ast

    tree = ast.parse((ROOT / "cli.py").read_text())
    sizes = {}
    for f in tree.body:
        if isinstance(f, ast.FunctionDef) and any("command" in ast.unparse(d) for d in f.decorator_list):
            body = f.body[1:] if isinstance(f.body[0], ast.Expr) and isinstance(f.body[0].value, ast.Constant) else f.body
            sizes[f.name] = body[-1].end_lineno - body[0].lineno + 1
    assert len(sizes) >= 20, sizes
    assert {k: v for k, v in sizes.items() if v > 12} == {}
    assert not [f for f in tree.body if isinstance(f, (ast.ClassDef,))]  # no library code hiding in the CLI

def test_the_demos_modules_stay_small_and_the_episode_layout_is_spelled_once():
    """Issue 35: no module of mov3d/demos over 450 lines (rosbag.py had grown to 906, eight concepts), and the
    episode layout's path (<task>/all_variations/episodes/episode<N>) only in mov3d.demos.format (episode_dir)."""
    sizes = {p.relative_to(ROOT).as_posix(): len(p.read_text().splitlines()) for p in (ROOT / "demos").rglob("*.py")}
    assert len(sizes) >= 12 and {k: v for k, v in sizes.items() if v > 450} == {}
    spelled = sorted(p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*.py") if "all_variations" in p.read_text())
    assert spelled == ["demos/format.py"]
