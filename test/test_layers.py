"""The layering of docs/ARCHITECTURE.md ("Layout"): a module imports only from its own layer and
the layers before it (read from the source with ast; imports inside functions count too)."""
import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Lowest first; the longest matching prefix names a module's layer.
LAYERS = [
    ("common", ["wm_monitor.common"]),
    ("sim core", ["sim_bridge.airframe", "sim_bridge.faults", "sim_bridge.quadcopter", "sim_bridge.stepping", "sim_bridge.failsafe"]),
    ("task", ["wm_monitor.task"]),
    ("envs", ["wm_monitor.envs"]),
    ("agent", ["wm_monitor.agent"]),
    ("monitor", ["wm_monitor.monitor"]),
    ("runtime", ["wm_monitor.runtime"]),
    ("mavlink", ["wm_monitor.mavlink", "sim_bridge.mavlink_vehicle"]),
    ("ros", ["wm_monitor.ros", "sim_bridge.bridge_node", "sim_bridge.entry_points", "policy_node"]),
    ("evaluation", ["wm_monitor.evaluation"]),
    ("tools", ["wm_monitor.tools"]),
]
OURS = ("wm_monitor", "sim_bridge", "policy_node")


def layer_of(module: str):
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def imported_modules(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno


def test_every_module_is_in_a_layer():
    unplaced = []
    for path in sorted(p for top in OURS for p in (REPO / top).rglob("*.py")):
        module = ".".join(path.relative_to(REPO).with_suffix("").parts)
        if not module.endswith("__init__") and layer_of(module) is None:
            unplaced.append(module)
    assert not unplaced, f"not in any layer of test_layers.LAYERS / ARCHITECTURE.md Layout: {unplaced}"


def test_no_module_imports_from_a_later_layer():
    wrong = []
    for path in sorted(p for top in OURS for p in (REPO / top).rglob("*.py")):
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        own = layer_of(module)
        if own is None:
            continue
        for imported, line in imported_modules(ast.parse(path.read_text())):
            if imported.split(".")[0] in OURS:
                other = layer_of(imported)
                if other is not None and other > own:
                    wrong.append(f"{path.relative_to(REPO)}:{line} ({LAYERS[own][0]}) imports {imported} "
                                 f"({LAYERS[other][0]})")
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)
