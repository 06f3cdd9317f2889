"""tdcr-loop: closed-loop control of a modular soft tendon-driven continuum robot with magnetic-inertial sensing.

One import namespace over the repository's four layers (``../shared/DESIGN.md``):

* ``tdcr.plants``: what produces measurements and takes commands (``RobotConfig``, the simulated robot)
* ``tdcr.estimation``: records -> ``Estimate`` (the paper's observers)
* ``tdcr.ctrl``: the Gymnasium environment, the policies (PID, MPC) and tuning; importing it registers
  ``tdcr/HeightHold-v0`` and ``tdcr/ShapeHold-v0``
* ``tdcr.experiments``: runners, metrics, recordings and the ``tdcr`` command line
* ``tdcr.benchmarks``: the on-demand benchmarks of ``tdcr bench``

Each layer lives in the repository's top-level folder of that name and is installed under ``tdcr``
(``pyproject.toml``, ``[tool.setuptools.package-dir]``).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tdcr-loop")
except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "unknown"
