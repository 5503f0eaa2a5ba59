"""The house: no import cycles between palro's modules, each module on its
floor (nothing imports from a higher floor), and zenoh only under bus/.

Local imports (inside functions) count too: a cycle or an arrow back up
hidden by a local import is still one in the design.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# installed package name -> folder
PACKAGES = {"palro_svc": ROOT / "palro_svc", "palro_cli": ROOT / "cli", "palro_sim": ROOT / "sim"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([pkg, *parts])] = path
    return mods


def _imports(path: Path, name: str, mods: dict[str, Path]) -> set[str]:
    out = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if sub in mods else base)
    return {m for m in out if m in mods and m != name}


def _graph():
    mods = _modules()
    return {name: _imports(path, name, mods) for name, path in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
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


def test_no_import_cycles_between_modules():
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_only_the_bus_package_imports_zenoh():
    graph_mods = _modules()
    users = sorted(
        name for name, path in graph_mods.items()
        if not name.startswith("palro_svc.bus")
        and any(isinstance(n, (ast.Import, ast.ImportFrom))
                and ("zenoh" in ([a.name for a in n.names] if isinstance(n, ast.Import) else [n.module or ""]))
                for n in ast.walk(ast.parse(path.read_text())))
    )
    assert users == []


# The floors of docs/layout.md, from the ground up: a module may import from
# its own floor and the ones below, never from one above. The longest prefix
# names a module's floor; a new package gets its floor here and in the doc.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("palro_svc", "palro_svc.errors", "palro_svc.paths", "palro_svc.store_io", "palro_svc.lifecycle"),
    ("palro_svc.bus",),
    ("palro_svc.rnnpb",),
    ("palro_svc.robot",),
    # The emulator is a robot backend: above the robot contract it implements.
    ("palro_svc.recorder", "palro_svc.trainer", "palro_svc.generator", "palro_sim"),
    ("palro_svc.coordinator", "palro_svc.voice", "palro_svc.viewer"),
    ("palro_svc.jobs",),
    ("palro_cli",),
)

# Arrows back up that are being removed, each with who removes it. An entry
# whose arrow is gone fails test_the_allowed_arrows_back_up_still_exist: delete it then.
ALLOWED_UP: dict[tuple[str, str], str] = {
    # rnnpb takes the joint names as an argument instead of knowing the robot's: the rnnpb helper.
    ("palro_svc.rnnpb.data", "palro_svc.robot.model"): "rnnpb helper",
}


def floor_of(module: str) -> int:
    best, floor = "", None
    for k, names in enumerate(FLOORS):
        for prefix in names:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
                best, floor = prefix, k
    if floor is None:
        raise AssertionError(f"{module} stands on no floor: give its package one in FLOORS and docs/layout.md")
    return floor


def _arrows_back_up(graph: dict[str, set[str]]) -> set[tuple[str, str]]:
    return {(a, b) for a, deps in graph.items() for b in deps if floor_of(b) > floor_of(a)}


def test_every_module_stands_on_a_floor():
    for name in _modules():
        floor_of(name)


def test_nothing_imports_from_a_higher_floor():
    up = _arrows_back_up(_graph()) - set(ALLOWED_UP)
    assert not up, f"imports from a higher floor (importer, imported), move one of each: {sorted(up)}"


def test_the_allowed_arrows_back_up_still_exist():
    gone = set(ALLOWED_UP) - _arrows_back_up(_graph())
    assert not gone, f"no longer imported, delete these from ALLOWED_UP: {sorted(gone)}"


def test_the_floor_check_sees_an_arrow_back_up():
    graph = {"palro_svc.bus.session": {"palro_svc.errors"}, "palro_svc.errors": {"palro_svc.robot.model"},
             "palro_svc.robot.model": set()}
    assert _arrows_back_up(graph) == {("palro_svc.errors", "palro_svc.robot.model")}


# "is `palro X` running?" is written once, in bus/registry.py (running_hint;
# bus.call(..., service=X) uses it). Files still writing their own, with who moves it:
OWN_HINTS: dict[str, str] = {}


def _hand_written_hints() -> set[str]:
    out = set()
    for path in _modules().values():
        rel = str(path.relative_to(ROOT))
        if rel != "palro_svc/bus/registry.py" and re.search(r"is `palro [a-z]", path.read_text()):
            out.add(rel)
    return out


def test_the_running_hint_is_written_once():
    own = _hand_written_hints() - set(OWN_HINTS)
    assert not own, f"write bus.call(..., service=NAME) or bus.running_hint(NAME) instead: {sorted(own)}"
    gone = set(OWN_HINTS) - _hand_written_hints()
    assert not gone, f"no longer writes its own hint, delete it from OWN_HINTS: {sorted(gone)}"
