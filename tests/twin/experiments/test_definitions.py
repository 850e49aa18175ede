"""The shared test plan: the twin's builders and the emulator's plant read the same table."""

from __future__ import annotations

import pytest

from emulator.plant import EXPERIMENTS as EMULATED
from emulator.plant import ROCK_HAND_TORQUE_NM
from twin.errors import ExperimentError
from twin.experiments.definitions import RIG_TESTS, RigTest, rig_test
from twin.experiments.registry import EXPERIMENTS, build_experiment
from twin.powertrain.models import get_model


def test_twin_and_emulator_run_the_same_plan() -> None:
    assert list(EXPERIMENTS) == list(RIG_TESTS) == list(EMULATED)
    for name, plan in RIG_TESTS.items():
        emulated = EMULATED[name]
        assert (emulated.mass_left_kg, emulated.mass_right_kg, emulated.rocking_cycles) == (
            plan.mass_left_kg, plan.mass_right_kg, plan.rock_cycles)


def test_builders_take_their_defaults_from_the_plan() -> None:
    rig = get_model("rig", with_bar=True)
    assert rig.load is not None
    t_m = rig.load.mean_load_torque_nm
    rocking = build_experiment("rocking", rig)
    assert rocking.parameters["hand_torque_nm"] == pytest.approx(3.0 * t_m)
    assert rocking.parameters["rock_cycles"] == RIG_TESTS["rocking"].rock_cycles
    assert rocking.duration_s == RIG_TESTS["rocking"].duration_s
    release = build_experiment("mass-release-2", rig)
    assert release.parameters["mass_left_kg"] == RIG_TESTS["mass-release-2"].mass_left_kg
    # the emulated hand is a documented perturbation of the plan, not the plan itself
    assert abs(ROCK_HAND_TORQUE_NM / rocking.parameters["hand_torque_nm"] - 1.0) > 0.1


def test_bad_plan_entries_are_refused() -> None:
    with pytest.raises(ExperimentError, match="unknown experiment 'x'"):
        rig_test("x")
    with pytest.raises(ExperimentError, match="'bad'"):
        RigTest("bad", "", mass_left_kg=-1.0)
    with pytest.raises(ExperimentError, match="rock_cycles"):
        RigTest("bad", "", rock_cycles=-1)
    assert RIG_TESTS["rocking"].hand_torque_nm(0.0) == 3.0  # a bare rig still gets a push
