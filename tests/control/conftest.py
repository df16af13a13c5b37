"""Shared designs for the controller's tests: computed once per session into a temporary
cache (the LMI, the trim table and the terminal sets take a few seconds)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from companion.control import (
    ControllerDesign,
    ControllerSettings,
    CopterDesign,
    FlyingWingController,
    ModelDesign,
    design_controller,
    design_copter,
    design_model,
)
from companion.guidance import CopterReference, build_copter_reference
from companion.guidance.synthetic import SyntheticVineyard, synthetic_vineyard


@pytest.fixture(scope="session")
def control_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("control-cache")


@pytest.fixture(scope="session")
def model_design(control_cache: Path) -> ModelDesign:
    return design_model(cache_dir=control_cache)


@pytest.fixture(scope="session")
def trmpc_design(model_design: ModelDesign, control_cache: Path) -> ControllerDesign:
    return design_controller(model_design, ControllerSettings(tube=True), control_cache)


@pytest.fixture(scope="session")
def mpc_design(model_design: ModelDesign, control_cache: Path) -> ControllerDesign:
    return design_controller(model_design, ControllerSettings(tube=False), control_cache)


@pytest.fixture
def make_controller(trmpc_design: ControllerDesign,
                    mpc_design: ControllerDesign) -> Callable[[bool], FlyingWingController]:
    """A fresh controller (its own solver state): TRMPC if True, the plain MPC if False."""

    def make(tube: bool) -> FlyingWingController:
        return FlyingWingController(trmpc_design if tube else mpc_design)

    return make


@pytest.fixture(scope="session")
def copter_design(control_cache: Path) -> CopterDesign:
    """The quadrotor's MPC design (hover model, DARE), in the session's cache."""
    return design_copter(cache_dir=control_cache)


@pytest.fixture(scope="session")
def vineyard() -> SyntheticVineyard:
    """Three lanes 2.5 m apart between 30 m rows on Parcel F's slope (25 % up the rows)."""
    return synthetic_vineyard()


@pytest.fixture(scope="session")
def vineyard_reference(vineyard: SyntheticVineyard) -> CopterReference:
    return build_copter_reference(vineyard.route_ne_m, vineyard.ground, rows=vineyard.rows)
