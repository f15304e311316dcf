"""No module of drake_pns imports a module of a higher layer.

The layers are the rooms of docs/DESIGN.md, section "Layout of the package", from the bottom
up; a module may import its own layer and the layers below it, never one above. Every import
counts, also one inside a function (a lazy import reaching upwards is still an upward
dependency). tests/test_isolation.py holds the other rule of the house: Drake rooms (scene,
envs) never import torch and learning never imports pydrake, whatever their order here.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "drake_pns"

LAYERS = (
    # plain definitions shared by everything: configs, files, geometry, property sets, the
    # threshold computations, the switch rule, plots, the task objects
    (
        "base",
        (
            "config",
            "io",
            "layout",
            "properties",
            "uncertainty",
            "sensitivity",
            "switching",
            "plotting",
            "tasks",
            "parallel",
        ),
    ),
    ("scene", ("scene",)),  # Drake models and builders
    ("envs", ("envs",)),  # training environments on the scenes
    ("learning", ("learning",)),  # networks, PPO, estimator, checkpoints (torch only)
    ("bundle", ("bundle",)),  # a task's networks, built and loaded; the checkpoint folder
    ("evaluation", ("evaluation",)),  # one-shot episodes in the training simulator
    ("deploy", ("deploy",)),  # the deployed Drake diagram and its evaluation
    ("training", ("training",)),  # the pipeline's stages
    ("apps", ("demo", "bench", "baselines")),  # what the commands run
    ("cli", ("cli",)),  # `pns`
)
"""Bottom to top: (layer name, the modules or packages of drake_pns in it)."""

EXCEPTIONS = {
    # (importing module, imported module): why it must stay for now. None today; an entry here
    # names a known upward import until it is removed.
}


def _rank(module):
    """The layer index of a dotted drake_pns module name (a package covers its submodules)."""
    if module == "drake_pns":
        return 0  # the package's own __init__: a docstring and the version
    parts = module.split(".")[1:]
    for rank, (_, names) in enumerate(LAYERS):
        if parts[0] in names:
            return rank
    raise KeyError(module)


def _module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(dotted):
    rel = Path(*dotted.split("."))
    return (PACKAGE.parent / rel).with_suffix(".py").is_file() or (
        PACKAGE.parent / rel / "__init__.py"
    ).is_file()


def _imports(module, source):
    """(imported drake_pns module, line) for every import in `source`, at any depth."""
    is_package = (PACKAGE.parent / Path(*module.split("."))).is_dir()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "drake_pns":
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolved against the importing module's package
                package = module.split(".") if is_package else module.split(".")[:-1]
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            if base.split(".")[0] != "drake_pns":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield (sub if _is_module(sub) else base), node.lineno


def _violations(sources):
    """{module: source} -> 'importer (layer) imports imported (layer), line n' for each upward import."""
    out = []
    for module, source in sorted(sources.items()):
        for imported, line in _imports(module, source):
            if _rank(imported) > _rank(module) and (module, imported) not in EXCEPTIONS:
                out.append(
                    f"{module} ({LAYERS[_rank(module)][0]}) imports {imported} "
                    f"({LAYERS[_rank(imported)][0]}), line {line}"
                )
    return sorted(set(out))  # one line per import statement, not per imported name


def _package_sources():
    return {_module_name(p): p.read_text() for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_module_has_a_layer():
    unplaced = []
    for module in _package_sources():
        try:
            _rank(module)
        except KeyError:
            unplaced.append(module)
    assert not unplaced, f"modules without a layer in tests/test_layers.py LAYERS: {unplaced}"


def test_no_module_imports_a_higher_layer():
    violations = _violations(_package_sources())
    assert not violations, "upward imports:\n" + "\n".join(violations)


def test_known_exceptions_still_exist():
    """An exception whose import is gone must leave EXCEPTIONS (the list stays true)."""
    sources = _package_sources()
    stale = [
        pair for pair in EXCEPTIONS if pair[1] not in {m for m, _ in _imports(pair[0], sources[pair[0]])}
    ]
    assert not stale, f"EXCEPTIONS no longer needed: {stale}"


@pytest.mark.parametrize(
    "module, source, upward",
    [
        ("drake_pns.bundle", "from drake_pns.training.task_policy import TaskPolicyConfig\n", True),
        ("drake_pns.bundle", "def f():\n    from drake_pns.training import task_policy\n", True),  # lazy
        ("drake_pns.envs.vec_env", "import drake_pns.deploy.diagram\n", True),
        ("drake_pns.properties", "from drake_pns import evaluation\n", True),
        ("drake_pns.learning.ppo", "from . import rollout\nfrom .. import bundle\n", True),  # relative
        ("drake_pns.training.pipeline", "from drake_pns.bundle import load_bundle\n", False),
        ("drake_pns.cli", "from drake_pns import demo, layout\n", False),
        ("drake_pns.scene.sim", "from drake_pns.scene import hifi\n", False),  # the same layer
    ],
)
def test_the_check_finds_upward_imports(module, source, upward):
    assert bool(_violations({module: source})) == upward


def _cycles(sources):
    """Import cycles between drake_pns modules (every import, also inside functions), each as
    a sorted tuple of the modules of one strongly connected component larger than one."""
    graph = {m: {i for i, _ in _imports(m, s) if i != m and i in sources} for m, s in sources.items()}
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(tuple(sorted(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_import_cycles_within_a_layer():
    """Within a layer imports may point either way, but never in a circle (the restitution map
    and the calibration procedure that needs a simulator used to import each other)."""
    assert not _cycles(_package_sources())


def test_the_cycle_check_finds_a_lazy_cycle():
    sources = {
        "drake_pns.scene.sim": "from drake_pns.scene.restitution import load_restitution_map\n",
        "drake_pns.scene.restitution": "def f():\n    from drake_pns.scene.sim import SceneSim\n",
        "drake_pns.scene.models": "",
    }
    assert _cycles(sources) == [("drake_pns.scene.restitution", "drake_pns.scene.sim")]
