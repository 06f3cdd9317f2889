"""On-demand benchmarks, run by ``tdcr bench [NAME ...] [--json]``.

Each module registers functions that return a list of ``{"name", "value",
"unit"}`` results. Figures are medians over repeats measured in one run;
this machine is shared, so compare ratios within a run, not across runs.
"""

from __future__ import annotations

import importlib
from typing import Callable

#: benchmark name -> (module, function); a function may return several results
REGISTRY: dict[str, tuple[str, str]] = {
    "sim_rtf_n9": ("tdcr.benchmarks.sim", "sim_rtf_n9"),
    "sim_rtf_n32": ("tdcr.benchmarks.sim", "sim_rtf_n32"),
    "coil_field_evals_per_s": ("tdcr.benchmarks.coil", "coil_field"),
    "quaternion_update_us": ("tdcr.benchmarks.observer", "quaternion_update"),
    "observer_update_us": ("tdcr.benchmarks.observer", "fused_update"),
    "replay_frames_per_s": ("tdcr.benchmarks.replay", "replay_frames"),
    "mpc_height_solve_ms": ("tdcr.benchmarks.control", "mpc_height_solve"),
    "mpc_shape_solve_ms": ("tdcr.benchmarks.control", "mpc_shape_solve"),
    "env_steps_per_s": ("tdcr.benchmarks.control", "env_steps"),
    "vector_env_steps_per_s": ("tdcr.benchmarks.control", "vector_env_steps"),
    "long_run_rss_growth_mb": ("tdcr.benchmarks.memory", "long_run_rss"),
    "hardware_loop_latency_ms_p99": ("tdcr.benchmarks.hardware", "hardware_loop_latency"),
}


def _resolve(name: str) -> Callable[..., list[dict]]:
    module, func = REGISTRY[name]
    return getattr(importlib.import_module(module), func)


def run_benchmarks(names: list[str] | None = None, *, quick: bool = False) -> list[dict]:
    names = list(names or REGISTRY)
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise ValueError(f"bench: expected benchmark names among {', '.join(REGISTRY)}, got {', '.join(unknown)}")
    results: list[dict] = []
    for n in names:
        results.extend(_resolve(n)(quick=quick))
    return results
