"""The boundary (DESIGN.md): estimation/ and ctrl/ see only what a real robot produces, and files made from it.

Walks the syntax tree of every module in estimation/ and ctrl/ (comments and docstrings do not count)
and fails on: an import of the simulator (``tdcr.plants.sim``) or of a higher layer
(``tdcr.experiments``); a read of the simulator's realism switches, manufacturing spread or seeds;
a call of the simulated plant's private physics (its true tendon tension); ground truth anywhere but
the env's one named path into ``info``; a read of the truth's ``info["true_*"]`` keys (scoring lives in
experiments/: the height-hold protocol and the tuner take the scoring height as a function).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("estimation", "ctrl")
FORBIDDEN_MODULES = ("tdcr.plants.sim", "tdcr.experiments", "plants.sim", "mujoco")
#: attributes and names that only the simulator has
FORBIDDEN_ATTRIBUTES = {"realism", "spread", "robot_seed", "sample_spread", "robot_spread", "heading0_rad",
                        "drift_per_rad", "soft_iron"}
#: where ground truth may appear: the env's path into info (and nowhere in estimation/)
TRUTH_ALLOWED = {"ctrl/env.py"}


def modules():
    return sorted(p for layer in LAYERS for p in (ROOT / layer).rglob("*.py"))


def violations(path: Path, root: Path = ROOT) -> list[str]:
    rel = path.relative_to(root).as_posix()
    tree = ast.parse(path.read_text(), filename=rel)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            names = []
        for name in names:
            if any(name == m or name.startswith(m + ".") for m in FORBIDDEN_MODULES):
                out.append(f"{rel}:{node.lineno}: imports {name}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "tendon_tension_N":
            out.append(f"{rel}:{node.lineno}: calls the simulated plant's true tension .tendon_tension_N()")
        if isinstance(node, ast.Attribute) and node.attr in FORBIDDEN_ATTRIBUTES:
            out.append(f"{rel}:{node.lineno}: reads .{node.attr}")
        if isinstance(node, ast.Name) and node.id in FORBIDDEN_ATTRIBUTES:
            out.append(f"{rel}:{node.lineno}: uses {node.id}")
        if isinstance(node, (ast.arg, ast.keyword)) and (node.arg or "") in FORBIDDEN_ATTRIBUTES:
            out.append(f"{rel}:{node.lineno}: takes {node.arg}")
        truth = (isinstance(node, ast.Name) and node.id == "GroundTruth") or (
            isinstance(node, ast.alias) and node.name == "GroundTruth")
        if truth and rel not in TRUTH_ALLOWED:
            out.append(f"{rel}:{getattr(node, 'lineno', '?')}: uses GroundTruth")
        # the env's truth leaves it under info["true_*"]: only scoring code (experiments/) reads those keys
        if (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("true_")
                and rel not in TRUTH_ALLOWED):
            out.append(f"{rel}:{node.lineno}: names the truth's info key {node.value!r}")
    return sorted(set(out))


def test_estimation_and_ctrl_see_only_measurements():
    found = [v for p in modules() for v in violations(p)]
    assert modules(), "no modules found: the walk looks in the wrong place"
    assert not found, "the boundary is crossed:\n" + "\n".join(found)


def test_truth_enters_the_env_only_through_its_named_path():
    """In ctrl/env.py, GroundTruth records are handed to ``_truth_for_info`` and the truth's contents are read only
    by the methods that put it into info, the sim-only safety check and the drawing."""
    tree = ast.parse((ROOT / "ctrl" / "env.py").read_text())
    readers = set()
    for fn in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
        for node in ast.walk(fn):
            if isinstance(node, ast.Attribute) and node.attr == "_truth" and isinstance(node.ctx, ast.Load):
                readers.add(fn.name)
    assert readers <= {"_truth_for_info", "_info", "_safety", "_draw"}, readers


@pytest.mark.parametrize("snippet, expected", [
    ("from tdcr.plants.sim.plant import SimPlant\n", "imports tdcr.plants.sim"),
    ("import tdcr.experiments.sim_robot\n", "imports tdcr.experiments"),
    ("def f(config):\n    return config.realism.axial_stiffness_N_per_m\n", "reads .realism"),
    ("def f(plant):\n    return plant.tendon_tension_N()\n", "calls the simulated plant's true tension"),
    ("def f(make, k):\n    return make(robot_seed=k)\n", "takes robot_seed"),
    ("from tdcr.plants.measurements import GroundTruth\n", "uses GroundTruth"),
    ("def f(info):\n    return info['true_tip_height_m']\n", "names the truth's info key"),
])
def test_the_walk_sees_each_kind_of_violation(tmp_path, snippet, expected):
    """The walk itself can fail: each kind of crossing, planted in a module of estimation/, is found."""
    (tmp_path / "estimation").mkdir()
    planted = tmp_path / "estimation" / "planted.py"
    planted.write_text(snippet)
    found = violations(planted, tmp_path)
    assert any(expected in v for v in found), found
