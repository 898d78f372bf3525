"""Shared fixtures: random stable LTI systems and noise-free / noisy data from them."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from models.lti import random_system  # noqa: F401  (re-exported for the tests)
from toolbox import available_solvers


def simulate(sys, u, x0=None, noise=0.0, seed=0):
    """Simulate y(k) = C x(k) + D u(k), x(k+1) = A x(k) + B u(k); returns (y, x_final)."""
    A, B, C, D = sys
    rng = np.random.default_rng(seed)
    x = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, float)
    ys = []
    for uk in u:
        ys.append(C @ x + D @ uk)
        x = A @ x + B @ uk
    y = np.array(ys)
    if noise:
        y = y + noise * rng.standard_normal(y.shape)
    return y, x


def data_of(tmp_path):
    """The data runs a study run wrote into ``tmp_path / "run"`` (its ``data.h5``)."""
    from identification.datasets import load_dataset

    return list(load_dataset(tmp_path / "run" / "data.h5"))


@pytest.fixture(scope="session")
def lti_data():
    """Noise-free data of a 2-input, 2-output, order-4 system."""
    sys = random_system(4, 2, 2, seed=3, direct=True)
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (400, 2))
    y, _ = simulate(sys, u)
    return sys, u, y


SOLVER_NAMES = available_solvers()

# Test tiers: ``pytest -m "not slow"`` is the fast tier (no SUMO, no city, no docs build, no Dask cluster);
# ``make test`` runs everything. Whole modules that simulate in SUMO or build the docs are slow,
# and so is any test whose id names a SUMO or city backend.
SLOW_MODULES = {"test_sumo.py", "test_city.py", "test_docs.py", "test_networks.py", "test_plant_protocol.py",
                "test_scenario.py", "test_city_study.py", "test_sweep.py", "test_readme.py"}
SLOW_WORDS = ("sumo", "city", "libsumo", "traci")


def pytest_collection_modifyitems(config, items):
    """Mark the slow tier (see ``SLOW_MODULES``); a test can also be marked ``slow`` by hand."""
    for item in items:
        name = item.nodeid.lower()
        if item.path.name in SLOW_MODULES or any(w in name for w in SLOW_WORDS):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(params=SOLVER_NAMES)
def solver(request):
    """Every supported QP plugin that loads in this CasADi build."""
    return request.param


def load_example(name):
    """Import ``examples/<name>.py`` as a module (the folder is not a package)."""
    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"examples_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
