"""The package's shape, read from the source with ``ast`` (no dgslam module is imported):

(a) no import cycles between modules (module-level imports; those under ``if TYPE_CHECKING:`` do not run);
(b) every import goes to a package of the same or a lower layer (:data:`LAYERS`);
(c) no module over :data:`MAX_LINES` lines;
(d) imports inside functions only of the optional or slow third-party packages of :data:`LAZY_ALLOWED`; a
    dgslam module or the standard library is imported at the top of the module.

Each failure lists every violation as ``path:line: statement (why)``. ``python tests/test_layers.py`` prints them
all, grouped by file.
"""
from __future__ import annotations

import ast
import functools
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "dgslam"
MAX_LINES = 400

# Bottom to top: a module may import its own layer and the layers below it. The order is the pipeline of STYLE.md
# ("the folders show the pipeline"), moved where the code needs it.
LAYERS: list[tuple[str, ...]] = [
    # Import nothing from dgslam: file, thread and CLI helpers; SE(3) and camera math (the one pose convention);
    # YAML -> typed config loading (``dgslam/config.py``, "config"). "dgslam" is the package's own __init__.
    (PACKAGE, "config", "geometry", "utils"),
    # Sequences, frames, cameras and the synthetic generator: geometry (intrinsics) and config only.
    ("data",),
    # Motion masks (depth warp, semantic prior, fusion) from frames and poses. Below the front end, which sees
    # frames and may weight its BA by a mask, as mapping (above) does.
    ("masks",),
    # DROID-style coarse tracking on frames (data, geometry).
    ("frontend",),
    # The Gaussian map's parameters, SH and PLY files; then the renderer, which needs the map's SH (gaussians.sh).
    ("gaussians",),
    ("render",),
    # Map optimisation: renders the map (render, gaussians) and weights it by the motion masks (masks).
    ("mapping",),
    # Fine tracking: the same render losses as the mapper (tracking.fine imports mapping.losses), hence above
    # mapping rather than beside it.
    ("tracking",),
    # Metrics, trajectory files and the evaluation tools. The SLAM run uses them while it runs (slam.config holds
    # the EvalConfig, slam.outputs writes the trajectories and the mesh with eval.trajectory and eval.mesh, slam.run
    # scores itself at the end), so eval lies below slam, above the parts its tools drive (eval.frontend_bench ->
    # frontend, eval.map_views -> render and mapping, eval.realism -> frontend and data). Nothing in eval knows
    # the loop.
    ("eval",),
    # The SLAM loop: builds the parts above from their configs and runs them on a sequence.
    ("slam",),
    # Applications of the loop, none of which the loop knows: sweeps run ``dgslam run`` processes (sweep.spec reads
    # a run's config with slam.run), train fits the front end's network, viz shows a run (the viewer is an outer
    # layer the loop reaches through hooks only, STYLE.md "nerfstudio's viewer"; nothing in slam imports it).
    ("sweep", "train", "viz"),
    # The ``dgslam`` command over all of them (and the test hook cli.resume_check, which wraps ``dgslam run``).
    ("cli",),
]

# Third-party packages a function may import: optional ones (an extra, or not declared in pyproject.toml) and the
# declared ones that are slow to import and needed by few commands. Everything else (dgslam, the standard library,
# torch, numpy, cv2, scipy, yaml, tqdm) is imported at the top of its module.
LAZY_ALLOWED = {
    "gsplat": "extra [cuda]: the CUDA render backend",
    "ai_edge_litert": "extra [mediapipe]: the semantic prior's segmenter",
    "torch.utils.tensorboard": "needs tensorboard, not a dependency",
    "imageio": "not declared (it comes with viser)",
    "viser": "imported only with --viewer or by dgslam view (pyproject.toml)",
    "ray": "imported only by dgslam sweep (pyproject.toml)",
    "open3d": "seconds to import: TSDF meshes, the synthetic ray caster, the Open3D odometry baseline",
    "trimesh": "about a second: mesh files of the reconstruction metrics",
    "matplotlib": "about a second with pyplot; figures only (and the backend is chosen before pyplot)",
    "torch.utils.cpp_extension": "only to build the CPU kernel just in time",
}


@dataclass(frozen=True)
class Import:
    module: str  # the importing module, dotted
    path: str  # its file, relative to the project root
    line: int
    target: str  # the imported module, absolute and dotted (a dgslam target: the module file it names)
    text: str  # the statement, as written
    in_function: bool
    type_checking: bool  # under ``if TYPE_CHECKING:``

    def where(self) -> str:
        return f"{self.path}:{self.line}: {self.text}"


def module_files() -> dict[str, Path]:
    """Every module under dgslam/: dotted name -> file (a package is its ``__init__.py``)."""
    out = {}
    for p in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _statements(tree: ast.AST):
    """``(node, in_function, type_checking)`` for every import statement of a module."""
    def walk(node, in_function, type_checking):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, in_function, type_checking
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                for n in child.body:
                    yield from walk(ast.Module(body=[n], type_ignores=[]), in_function, True)
                for n in child.orelse:
                    yield from walk(ast.Module(body=[n], type_ignores=[]), in_function, type_checking)
            else:
                inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                yield from walk(child, inner, type_checking)
    yield from walk(tree, False, False)


def _dgslam_module(name: str, modules: dict[str, Path]) -> str:
    """The module file a dotted dgslam name lives in (``dgslam.render.render.render`` -> ``dgslam.render.render``)."""
    while name not in modules and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


@functools.lru_cache(maxsize=1)
def collect_imports() -> tuple[dict[str, Path], list[Import], list[str]]:
    """Every import of every module, and the dgslam names that are no module's (stale imports after a move)."""
    modules = module_files()
    found: list[Import] = []
    unknown: list[str] = []
    for mod, path in modules.items():
        rel = str(path.relative_to(ROOT))
        is_pkg = path.name == "__init__.py"
        for node, in_function, tc in _statements(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
            text = ast.unparse(node)
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    parts = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    parts = parts[: len(parts) - (node.level - 1)]
                    base = ".".join(parts + ([node.module] if node.module else []))
                # a dgslam name is its module (or the package's, for a name defined there); a third-party one is
                # kept whole (``from torch.utils import cpp_extension`` -> ``torch.utils.cpp_extension``)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules or base.split(".")[0] != PACKAGE
                           else base for a in node.names]
            for t in dict.fromkeys(targets):
                if t.split(".")[0] == PACKAGE:
                    m = _dgslam_module(t, modules)
                    if m == PACKAGE and t != PACKAGE and not _names_in_root(node):
                        unknown.append(f"{rel}:{node.lineno}: {text} (no module {t})")
                    t = m
                    if t == mod:
                        continue
                found.append(Import(mod, rel, node.lineno, t, text, in_function, tc))
    return modules, found, unknown


def _names_in_root(node) -> bool:
    """``from dgslam import __version__``-style imports of the root package's own names."""
    return isinstance(node, ast.ImportFrom) and node.module == PACKAGE and node.level == 0


def package_of(module: str) -> str:
    """``dgslam.render.output`` -> ``render``; ``dgslam.config`` -> ``config``; ``dgslam`` -> ``dgslam``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def layer_index() -> dict[str, int]:
    return {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


# ------------------------------------------------------------------------------------------------- the checks
def cycle_violations() -> list[str]:
    """Module-level imports that close a cycle. Importing ``dgslam.a.b`` runs ``dgslam/a/__init__.py`` first, so
    such an import also leads to the packages on its path (except the importer's own packages, which are always
    being imported already)."""
    modules, imports, _ = collect_imports()
    edges: dict[str, dict[str, list[Import]]] = defaultdict(lambda: defaultdict(list))
    for im in imports:
        if im.in_function or im.type_checking or im.target.split(".")[0] != PACKAGE:
            continue
        parts = im.target.split(".")
        own = {".".join(im.module.split(".")[:k]) for k in range(1, im.module.count(".") + 2)}
        for k in range(2, len(parts) + 1):
            t = ".".join(parts[:k])
            if t in modules and t not in own and t != im.module:
                edges[im.module][t].append(im)
    sccs = _strongly_connected(list(modules), {a: list(b) for a, b in edges.items()})
    out = []
    for comp in sccs:
        members = set(comp)
        lines = [f"cycle among {len(comp)} modules: {', '.join(sorted(comp))}"]
        for a in sorted(comp):
            for b, ims in sorted(edges.get(a, {}).items()):
                if b in members:
                    lines += [f"    {im.where()}  ({a} -> {b})" for im in ims]
        out.append("\n".join(lines))
    return out


def _strongly_connected(nodes: list[str], graph: dict[str, list[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of more than one node (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    result = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(graph.get(root, ())))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph.get(w, ()))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        result.append(comp)
    return result


def layer_violations() -> list[str]:
    """dgslam imports (at any level, type-only ones too: a lower layer must not know a higher one's types) that
    go up, and packages :data:`LAYERS` does not place."""
    modules, imports, unknown = collect_imports()
    rank = layer_index()
    out = list(unknown)
    for pkg in sorted({package_of(m) for m in modules} - set(rank)):
        out.append(f"dgslam/{pkg}: package {pkg!r} has no layer in tests/test_layers.py LAYERS")
    for im in imports:
        if im.target.split(".")[0] != PACKAGE:
            continue
        a, b = package_of(im.module), package_of(im.target)
        if a in rank and b in rank and rank[b] > rank[a]:
            out.append(f"{im.where()}  (layer {a} imports the higher layer {b})")
    return sorted(set(out))


def size_violations() -> list[str]:
    out = []
    for path in module_files().values():
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES:
            out.append(f"{path.relative_to(ROOT)}:1: {n} lines (at most {MAX_LINES})")
    return out


def _allowed_lazily(target: str) -> bool:
    return any(target == p or target.startswith(p + ".") for p in LAZY_ALLOWED)


def function_import_violations() -> list[str]:
    _, imports, _ = collect_imports()
    stdlib = set(sys.stdlib_module_names)
    out = []
    for im in imports:
        if not im.in_function or im.type_checking:
            continue
        top = im.target.split(".")[0]
        if top == PACKAGE:
            why = "a dgslam module: import it at the top (where that closes a cycle, restructure)"
        elif top in stdlib:
            why = "the standard library: import it at the top"
        elif not _allowed_lazily(im.target):
            why = f"{top} is neither optional nor slow to import (LAZY_ALLOWED): import it at the top"
        else:
            continue
        out.append(f"{im.where()}  ({why})")
    return sorted(set(out))


CHECKS = {
    "cycles": cycle_violations,
    "layers": layer_violations,
    "size": size_violations,
    "function-level imports": function_import_violations,
}


def _fail_with(violations: list[str], what: str) -> None:
    if violations:
        pytest.fail(f"{len(violations)} {what}:\n" + "\n".join(sorted(violations)), pytrace=False)


def test_no_import_cycles():
    _fail_with(cycle_violations(), "import cycles (module-level imports)")


def test_imports_go_to_the_same_or_a_lower_layer():
    _fail_with(layer_violations(), "imports of a higher layer")


def test_no_module_over_the_line_limit():
    _fail_with(size_violations(), f"modules over {MAX_LINES} lines")


def test_function_level_imports_only_of_optional_packages():
    _fail_with(function_import_violations(), "function-level imports outside LAZY_ALLOWED")


# The slow twin of the import walk: on this file's own examples, what the checks above are built on.
def test_the_import_walk_on_examples(tmp_path):
    src = ("from __future__ import annotations\nimport os\nfrom typing import TYPE_CHECKING\n"
           "if TYPE_CHECKING:\n    from dgslam.slam.run import main\n"
           "class A:\n    import json\n"
           "def f():\n    import cv2\n    def g():\n        from . import x\n    return lambda: 0\n")
    got = [(ast.unparse(n), f, t) for n, f, t in _statements(ast.parse(src))]
    assert got == [("from __future__ import annotations", False, False), ("import os", False, False),
                   ("from typing import TYPE_CHECKING", False, False), ("from dgslam.slam.run import main", False, True),
                   ("import json", False, False), ("import cv2", True, False), ("from . import x", True, False)]
    assert package_of("dgslam.render.output") == "render" and package_of("dgslam.config") == "config"
    assert package_of(PACKAGE) == PACKAGE
    assert sorted(map(sorted, _strongly_connected(list("abcd"), {"a": ["b"], "b": ["c"], "c": ["a", "d"]}))) == [
        ["a", "b", "c"]]
    assert _allowed_lazily("matplotlib.pyplot") and not _allowed_lazily("matplotlibx") and not _allowed_lazily("cv2")


def test_every_package_has_a_layer_once():
    names = [pkg for layer in LAYERS for pkg in layer]
    assert len(names) == len(set(names))
    assert {package_of(m) for m in module_files()} <= set(names)


def main() -> int:
    by_file: dict[str, list[str]] = defaultdict(list)
    for what, check in CHECKS.items():
        for v in check():
            first = v.splitlines()[0]
            key = first.split(":", 1)[0] if not first.startswith("cycle") else "(cycles)"
            by_file[key].append(f"[{what}] {v}")
    for f in sorted(by_file):
        print(f"{f}:")
        for v in sorted(by_file[f]):
            print("  " + v.replace("\n", "\n  "))
    print(f"{sum(map(len, by_file.values()))} violations in {len(by_file)} files")
    return 1 if by_file else 0


if __name__ == "__main__":
    sys.exit(main())
