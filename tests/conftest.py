"""Shared fixtures: the default robot, its problem, and generated + compiled solvers.

Each generated folder lives in a pytest tmp_path; compiled cffi modules are cached by
content hash outside the source tree (firmware_sim.build.cache_root)."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.condense import condense, problem_from_config
from codegen.render import GenerateOptions, generate
from codegen.robot import load_robot
from firmware_sim.sil.build import CompiledSolver


@pytest.fixture(scope="session")
def config():
    return load_robot()


@pytest.fixture(scope="session")
def prob(config):
    return problem_from_config(config)


@pytest.fixture(scope="session")
def qp(prob):
    return condense(prob)


@pytest.fixture(scope="session")
def generated(config, tmp_path_factory):
    """The default robot generated in double (host) — returns the Generated record."""
    return generate(config, tmp_path_factory.mktemp("gen") / "mpc")


@pytest.fixture(scope="session")
def generated_float(config, tmp_path_factory):
    return generate(config, tmp_path_factory.mktemp("genf") / "mpc", GenerateOptions(float_type="float"))


@pytest.fixture(scope="session")
def solver(generated):
    return CompiledSolver(generated.out_dir)


@pytest.fixture(scope="session")
def solver_float(generated_float):
    return CompiledSolver(generated_float.out_dir)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
