"""The package's layers, checked from the source: each module imports only its own layer and those below.

    core < agents < data < runtime < lab < cli

core: config, the learners' registry, env spec and checks, files (no torch training code).
agents: learners, networks, losses, policy, normaliser, exploration (a learner knows no buffers, envs
or run directories). data: episodes, replay, HER, batches, demo sets (they may use the agents' policy,
normaliser and batch type). runtime: the API, trainer, rollouts, checkpoints, run directory,
distributed, signals. lab: sweeps, results, evaluation, rendering, recording and reading runs. The CLI
on top. Every import counts, also those inside functions (a lazy import is still a dependency).
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "herkit"
LAYERS = ("core", "agents", "data", "runtime", "lab", "cli")


def layer_of(module: str) -> str | None:
    """``herkit.agents.td3`` -> agents; ``herkit.cli`` -> cli; the package itself -> None (its facade)."""
    parts = module.split(".")
    if parts[0] != "herkit" or len(parts) == 1:
        return None
    return "cli" if parts[1] in ("cli", "__main__") else parts[1]  # not a layer: a facade name, flagged


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, herkit module) for every import in the file, at any depth, type-checking ones included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("herkit")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("herkit") and not node.level:
            if node.module == "herkit":  # from herkit import x: x is a subpackage, or the version
                found += [(node.lineno, f"herkit.{a.name}") for a in node.names if a.name != "__version__"]
            else:
                found.append((node.lineno, node.module))
    return found


MODULES = sorted(p for p in SRC.rglob("*.py") if p.name != "__init__.py" or p.parent != SRC)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_each_module_imports_only_its_layer_and_those_below(path):
    rel = path.relative_to(SRC)
    own = LAYERS.index(rel.parts[0] if len(rel.parts) > 1 else "cli")
    bad = [f"line {line}: {name}" for line, name in imports_of(path)
           if (layer := layer_of(name)) is not None and (layer not in LAYERS or LAYERS.index(layer) > own)]  # fmt: skip
    assert not bad, f"{rel} ({LAYERS[own]}) reaches up: {', '.join(bad)}"


def test_every_module_lives_in_a_layer():
    stray = [p.name for p in SRC.glob("*.py") if p.stem not in ("__init__", "__main__", "cli")]
    assert not stray, f"modules outside the layer subpackages: {stray}"
    assert sorted(p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()) == sorted(LAYERS[:-1])


def test_the_checker_sees_a_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from herkit.runtime.trainer import Trainer\n")
    assert imports_of(bad) == [(2, "herkit.runtime.trainer")] and layer_of("herkit.runtime.trainer") == "runtime"
    facade = tmp_path / "facade.py"
    facade.write_text("from herkit import __version__, lab, load_policy\n")
    assert imports_of(facade) == [(1, "herkit.lab"), (1, "herkit.load_policy")]  # the second: import it from its module
