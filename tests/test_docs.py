"""The documentation's example config and README verbs stay true to the code."""

from pathlib import Path

from tdcr.experiments.cli import build_parser
from tdcr.plants.robot import RobotConfig

ROOT = Path(__file__).resolve().parents[1]


def test_example_config_is_the_defaults():
    assert RobotConfig.from_toml(ROOT / "docs" / "robot.example.toml") == RobotConfig()


def test_readme_names_every_cli_verb():
    readme = (ROOT / "README.md").read_text()
    verbs = build_parser()._subparsers._group_actions[0].choices
    for verb in verbs:
        assert f"tdcr {verb}" in readme
