"""One import namespace: the design card's folders install as tdcr.plants, tdcr.estimation, ... and nothing else.

The wheel test builds the wheel, looks at what it would put in site-packages, installs it into a folder
of its own and imports from it outside the checkout.
"""

import ast
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("plants", "estimation", "ctrl", "experiments", "benchmarks")


def _python_files():
    for folder in (*LAYERS, "tdcr", "tests"):
        yield from (ROOT / folder).rglob("*.py")


def bare_layer_imports(source: str) -> list[str]:
    """The imports of ``source`` that name a layer at the top level (``import plants``, ``from ctrl.pid ...``)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [n for n in names if n.split(".")[0] in LAYERS]
    return found


def test_the_import_checker_sees_a_bare_import():
    assert bare_layer_imports("import plants.robot\nfrom ctrl.pid import HeightPID\nimport tdcr.ctrl\n") == \
        ["plants.robot", "ctrl.pid"]


def test_no_source_imports_a_layer_outside_the_tdcr_namespace():
    offenders = {str(p.relative_to(ROOT)): bad for p in _python_files() if (bad := bare_layer_imports(p.read_text()))}
    assert offenders == {}


def test_gymnasium_entry_points_and_benchmarks_name_tdcr_modules():
    import gymnasium as gym

    import tdcr.ctrl  # noqa: F401  (registers the environments)
    from tdcr.benchmarks import REGISTRY

    for env_id in ("tdcr/HeightHold-v0", "tdcr/ShapeHold-v0"):
        # the simulated robot's files are made above ctrl/ (the boundary): the entry point lives in experiments
        assert gym.registry[env_id].entry_point == "tdcr.experiments.sim_robot:make_env"
    assert all(module.startswith("tdcr.benchmarks.") for module, _ in REGISTRY.values())


def _editable() -> bool:
    """Whether the installed tdcr-loop (as seen from outside the checkout) is an editable install."""
    code = "from importlib import metadata; print(metadata.distribution('tdcr-loop').read_text('direct_url.json'))"
    out = subprocess.run([sys.executable, "-c", code], cwd="/", capture_output=True, text=True).stdout.strip()
    return out not in ("", "None") and json.loads(out).get("dir_info", {}).get("editable", False)


@pytest.mark.skipif(not _editable(), reason="tdcr-loop is not installed in editable mode")
def test_the_editable_install_maps_tdcr_onto_the_repository_folders(tmp_path):
    code = ("import tdcr.plants.robot, tdcr.ctrl.pid, tdcr.experiments.cli, tdcr.benchmarks; "
            "print(tdcr.plants.robot.__file__); print(tdcr.ctrl.pid.__file__)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    files = [Path(line) for line in out.stdout.split()]
    assert files == [ROOT / "plants" / "robot.py", ROOT / "ctrl" / "pid.py"]
    for layer in LAYERS:  # the bare names are not importable from outside the checkout
        probe = subprocess.run([sys.executable, "-c", f"import {layer}"], cwd=tmp_path, capture_output=True, text=True)
        assert probe.returncode != 0 and "No module named" in probe.stderr


def test_the_wheel_installs_only_tdcr_and_imports_outside_the_checkout(tmp_path):
    src = tmp_path / "src"  # a copy, so that the build leaves nothing in the checkout
    for folder in (*LAYERS, "tdcr"):
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels),
                    str(src)], check=True, capture_output=True, text=True)
    (wheel,) = wheels.glob("tdcr_loop-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert {t for t in top if not t.endswith(".dist-info")} == {"tdcr"}
    for layer in LAYERS:
        assert f"tdcr/{layer}/__init__.py" in names
    assert "tdcr/plants/sim/plant.py" in names and not any(n.startswith("tdcr/tests") for n in names)
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, text=True)
    code = ("import gymnasium as gym, tdcr.ctrl; from tdcr.plants.robot import RobotConfig; "
            "print(tdcr.ctrl.__file__); print(RobotConfig().n_modules); print('tdcr/HeightHold-v0' in gym.registry)")
    run = tmp_path / "elsewhere"
    run.mkdir()
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], cwd=run, capture_output=True, text=True, env=env, check=True)
    where, n, registered = out.stdout.split()
    assert Path(where).is_relative_to(site) and n == "9" and registered == "True"
    cli = subprocess.run([sys.executable, "-m", "tdcr", "--help"], cwd=run, capture_output=True, text=True, env=env)
    assert cli.returncode == 0 and "simulate" in cli.stdout
