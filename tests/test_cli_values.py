"""Bad numbers and files on the command line: one clear line naming the option or file, exit 2
for usage errors (argparse, refused before anything runs) and 1 for runtime errors, never a
traceback. Every case fails in argument parsing or parameter loading, so the whole file is fast."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from rigtwin.cli import main
from rigtwin.commands._common import (
    MAX_EMULATED_PHASE_S,
    finite_float,
    float_in,
    int_in,
    nonneg_float,
    positive_float,
    positive_int,
)

BUS = ["-i", "virtual", "-c", "values-test"]

# (argv, the option the error must name)
USAGE_CASES: list[tuple[list[str], str]] = [
    # the tracebacks seen in issue 15
    (["simulate", "mass-release-2", "--duration", "inf"], "--duration"),
    (["simulate", "mass-release-2", "--solver", "radau", "--max-step", "0"], "--max-step"),
    (["simulate", "mass-release-2", "--rtol", "-1"], "--rtol"),
    (["play", "x.mcap", *BUS, "--start-offset", "nan"], "--start-offset"),
    (["play", "x.mcap", *BUS, "--duration", "inf"], "--duration"),
    (["emulate", *BUS, "--pre", "nan"], "--pre"),
    (["emulate", *BUS, "--post", "nan"], "--post"),
    (["emulate", *BUS, "--post", "inf"], "--post"),
    (["demo", "--post", "inf"], "--post"),
    # non-finite numbers anywhere
    (["simulate", "rocking", "--hand-torque", "nan"], "--hand-torque"),
    (["simulate", "rocking", "--rock-frequency", "inf"], "--rock-frequency"),
    (["simulate", "rocking", "--rock-cycles", "0"], "--rock-cycles"),
    (["simulate", "at-clunk", "--duration", "nan"], "--duration"),
    (["simulate", "mass-release-2", "--dt", "nan"], "--dt"),
    (["simulate", "mass-release-2", "--dt", "0"], "--dt"),
    (["simulate", "mass-release-2", "--atol=-inf"], "--atol"),
    (["simulate", "mass-release-2", "--mass-left", "nan"], "--mass-left"),
    (["simulate", "mass-release-2", "--mass-right", "1e4"], "--mass-right"),
    (["simulate", "mass-release-2", "--arm", "nan"], "--arm"),
    (["simulate", "mass-release-2", "--mean-load", "-1"], "--mean-load"),
    (["simulate", "mass-release-2", "--max-memory-gb", "nan"], "--max-memory-gb"),
    (["play", "x.mcap", *BUS, "--rate", "inf"], "--rate"),
    (["play", "x.mcap", *BUS, "--start-offset", "-1"], "--start-offset"),
    (["emulate", *BUS, "--post", str(MAX_EMULATED_PHASE_S + 1)], "--post"),
    (["emulate", *BUS, "--rate-scale", "nan"], "--rate-scale"),
    (["emulate", *BUS, "--seed", "-1"], "--seed"),
    (["emulate", *BUS, "--test-id", "70000"], "--test-id"),
    (["emulate", *BUS, "--record-pre", "inf"], "--record-pre"),
    (["emulate", *BUS, "--record-post", "0"], "--record-post"),
    (["demo", "--pre", "nan"], "--pre"),
    (["demo", "--seed", "x"], "--seed"),
    (["record", "-o", "o.mcap", *BUS, "--duration", "nan"], "--duration"),
    (["record", "-o", "o.mcap", *BUS, "--duration", "1e300"], "--duration"),
    (["record", "-o", "o.mcap", *BUS, "--pre", "inf"], "--pre"),
    (["record", "-o", "o.mcap", *BUS, "--post", "nan"], "--post"),
    (["record", "-o", "o.mcap", *BUS, "--chunk-interval", "nan"], "--chunk-interval"),
    (["record", "-o", "o.mcap", *BUS, "--accel-threshold", "inf"], "--accel-threshold"),
    (["record", "-o", "o.mcap", *BUS, "--max-triggers", "0"], "--max-triggers"),
    (["record", "-o", "o.mcap", *BUS, "--rcvbuf", "-1"], "--rcvbuf"),
    (["record", "-o", "o.mcap", *BUS, "--mass-left", "nan"], "--mass-left"),
    (["live", *BUS, "--duration", "inf"], "--duration"),
    (["live", *BUS, "--post", "nan"], "--post"),
    (["live", *BUS, "--time-scale", "0"], "--time-scale"),
    (["live", *BUS, "--step-interval", "nan"], "--step-interval"),
    (["live", *BUS, "--dashboard-interval", "inf"], "--dashboard-interval"),
    (["live", *BUS, "--chunk-interval", "2"], "--chunk-interval"),
    (["live", *BUS, "--max-triggers", "-3"], "--max-triggers"),
    (["view", "x.rrd", "--duration", "nan"], "--duration"),
    (["view", "x.rrd", "--web-viewer-port", "70000"], "--web-viewer-port"),
]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit code and stderr of ``rigtwin ARGV`` run in this process (argparse's exit too)."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's usage error
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.mark.parametrize(("argv", "option"), USAGE_CASES,
                         ids=[" ".join(a) for a, _ in USAGE_CASES])
def test_bad_number_is_a_usage_error_naming_the_option(
        argv: list[str], option: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run(argv, capsys)
    last = err.strip().splitlines()[-1]
    assert code == 2, err
    assert last.startswith(f"rigtwin {argv[0]}: error: argument {option}"), last
    given = next(a.split("=", 1)[1] if "=" in a else argv[i + 1]
                 for i, a in enumerate(argv) if a.split("=", 1)[0] == option)
    assert repr(given) in last  # the value given is quoted back


def test_memory_of_the_output_is_refused_before_allocating(
        capsys: pytest.CaptureFixture[str]) -> None:
    # the 22 GB run that the kernel killed: 3 s at 1 ns is 3e9 samples of 26 float64
    code, err = _run(["simulate", "mass-release-2", "--dt", "1e-9"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "3000000001 samples" in err and "624 GB" in err and "--max-memory-gb 4" in err
    code, err = _run(["simulate", "mass-release-2", "--duration", "1e9"], capsys)
    assert code == 2 and "--max-memory-gb" in err


def test_memory_limit_is_the_estimate_and_can_be_raised() -> None:
    from rigtwin.commands.simulate import OptionError, check_memory
    from twin.powertrain.models import get_model

    rig = get_model("rig")  # 1 + 2 x 10 dof + 2 gaps + 3 twists = 26 float64 per sample
    check_memory(rig, 1.0, 1e-3, None, 1001 * 26 * 8 / 1e9)  # exactly at the limit: runs
    with pytest.raises(OptionError, match="1001 samples"):
        check_memory(rig, 1.0, 1e-3, None, 1000 * 26 * 8 / 1e9)
    with pytest.raises(OptionError):  # writing CSV needs 4x the result (measured)
        check_memory(rig, 1.0, 1e-3, Path("x.csv"), 3 * 1001 * 26 * 8 / 1e9)


@pytest.fixture
def not_utf8(tmp_path: Path) -> Path:
    f = tmp_path / "latin1.toml"
    f.write_bytes("[inertia]\n# Trägheit\nhub_kgm2 = 0.66\n".encode("latin-1"))
    return f


@pytest.mark.parametrize("argv", [
    ["simulate", "mass-release-2", "--params", "{f}"],
    ["modes", "--params", "{f}"],
    ["model", "export", "--params", "{f}", "--json", "-"],
], ids=lambda a: a[0])
def test_non_utf8_file_is_a_runtime_error_naming_it(
        argv: list[str], not_utf8: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run([a.format(f=not_utf8) for a in argv], capsys)
    assert code == 1
    assert err.strip().splitlines() == [
        f"rigtwin {argv[0]}: error: {not_utf8}: not a UTF-8 text file (byte 14: invalid "
        "continuation byte)"]


def test_non_utf8_calibration_file_is_a_parameter_error(not_utf8: Path) -> None:
    # what `rigtwin replay --calibration` and `live --sensor-map` load
    from twin.analysis.calibration import load_sensor_map
    from twin.errors import ParameterError

    with pytest.raises(ParameterError, match=r"latin1\.toml: not a UTF-8 text file \(byte 14"):
        load_sensor_map(not_utf8)


# -- the type functions themselves ------------------------------------------------------------


@pytest.mark.parametrize("text", ["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "", "x"])
def test_every_float_type_refuses_non_finite_and_words(text: str) -> None:
    for parse in (finite_float, positive_float, nonneg_float, float_in(-1.0, 1.0)):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)


def test_float_bounds_open_and_closed() -> None:
    assert finite_float("-1e300") == -1e300
    assert nonneg_float("0") == 0.0 and positive_float("1e-300") == 1e-300
    with pytest.raises(argparse.ArgumentTypeError, match=r"must be > 0, got '0'"):
        positive_float("0")
    closed, half = float_in(0.0, 1.0), float_in(0.0, 1.0, lo_open=True, hi_open=True)
    assert closed("0") == 0.0 and closed("1") == 1.0 and half("0.5") == 0.5
    for bad in ("0", "1", "-0.1", "1.1"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"in \(0, 1\)"):
            half(bad)
    assert math.copysign(1.0, nonneg_float("-0")) == -1.0  # -0 is 0: allowed


def test_int_types() -> None:
    assert positive_int("3") == 3 and int_in(0, 65535)("65535") == 65535
    for bad in ("0", "-1", "1.5", "nan", "1e3"):
        with pytest.raises(argparse.ArgumentTypeError):
            positive_int(bad)
    with pytest.raises(argparse.ArgumentTypeError, match=r"in 0\.\.65535"):
        int_in(0, 65535)("65536")


def test_a_bad_value_message_names_the_option_through_argparse() -> None:
    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    p.add_argument("--x", type=positive_float)
    with pytest.raises(argparse.ArgumentError, match=r"argument --x: must be a finite number > 0"):
        p.parse_args(["--x", "inf"])


# -- the library's own checks (the API is public) ---------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_config_dataclasses_refuse_non_finite_numbers(bad: float) -> None:
    from daq.errors import ConfigError
    from daq.play import PlayConfig
    from daq.trigger import TriggerConfig
    from emulator.rig import EmulatorConfig
    from twin.errors import ExperimentError
    from twin.live.online import OnlineConfig

    daq_cases = [
        lambda: EmulatorConfig(pre_s=bad), lambda: EmulatorConfig(post_s=bad),
        lambda: PlayConfig(start_offset_s=bad), lambda: PlayConfig(duration_s=bad),
        lambda: TriggerConfig(pre_s=bad), lambda: TriggerConfig(post_s=bad),
    ]
    for make in daq_cases:
        with pytest.raises(ConfigError, match="finite"):
            make()
    with pytest.raises(ExperimentError, match="ring_s must be finite"):
        OnlineConfig(ring_s=bad)


def test_solve_refuses_non_finite_options() -> None:
    from twin.errors import ExperimentError, SolverError
    from twin.experiments.registry import build_experiment
    from twin.powertrain.models import get_model
    from twin.solvers.integrate import check_tolerances, output_grid

    for args in ((0.0, 1e-6, 1e-12), (1e-4, -1.0, 1e-12), (1e-4, 1e-6, math.nan),
                 (1e-4, 1.0, 1e-12), (math.inf, 1e-6, 1e-12)):
        with pytest.raises(SolverError):
            check_tolerances(*args)
    with pytest.raises(SolverError, match="positive and finite"):
        output_grid(math.inf, 5e-4)
    rig = get_model("rig")
    for over in ({"duration_s": math.inf}, {"hand_torque_nm": math.nan},
                 {"rock_frequency_hz": math.inf}, {"arm_length_m": math.nan}):
        with pytest.raises(ExperimentError, match="finite"):
            build_experiment("rocking", rig, **over)
