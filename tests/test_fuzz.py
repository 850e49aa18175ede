"""Property-based fuzzing of every input a user hands rigtwin: recordings, parameter and
calibration files, DBC files and command-line numbers.

Each case must end in a clear error (a DaqError/TwinError, or a one-line ``rigtwin X: ...``
message with exit 1/2) or a correct result, never a traceback or a hang. The example count is
small by default (the share of ``make test`` stays well under a minute); ``make fuzz`` sets
``RIGTWIN_FUZZ_EXAMPLES`` for a long run.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import math
import os
import re
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import TypeVar

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.codec import Codec, load_dbc
from daq.errors import DaqError
from daq.recorder import Recorder, TestMetadata
from daq.schema import DEFAULT_DBC
from emulator.rig import EmulatorConfig, RigEmulator
from rigtwin import cli
from twin.analysis.calibration import load_sensor_map
from twin.errors import TwinError
from twin.model.modal import undamped_modes
from twin.model.paramfile import DEFAULT_RIG_PARAMS
from twin.model.rig import build_rig, load_rig_params

T = TypeVar("T")
EXAMPLES = int(os.environ.get("RIGTWIN_FUZZ_EXAMPLES", "12"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get(
    "RIGTWIN_FUZZ_EXAMPLES"), suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                     HealthCheck.too_slow])
HANG_S = 60  # one case; a real command on a 0.4 s recording takes well under a second
SENSORS_TOML = DEFAULT_RIG_PARAMS.parent / "sensors.toml"


class Hang(Exception):
    pass


@contextlib.contextmanager
def no_hang(what: str) -> Iterator[None]:
    def _alarm(_sig: int, _frame: FrameType | None) -> None:
        raise Hang(f"{what} took over {HANG_S} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(argv: list[str]) -> tuple[int, str]:
    """``rigtwin ARGV`` in-process; any exception escaping main() is a traceback for the user."""
    out, err = io.StringIO(), io.StringIO()
    with no_hang(" ".join(argv)), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse usage errors
            rc = exc.code if isinstance(exc.code, int) else 2
    text = out.getvalue() + err.getvalue()
    assert "Traceback" not in text, text
    assert rc in (0, 1, 2), (argv, rc, text)
    if rc:  # on stderr, or in the --json document on stdout
        assert text.strip(), f"{argv}: exit {rc} without a message"
    return rc, text


# --------------------------------------------------------------------------- recordings
@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "small.mcap"
    emu = RigEmulator(None, EmulatorConfig("mass-release-2", seed=3, pre_s=0.2, post_s=0.2))
    with Recorder(path, metadata=TestMetadata(test_id=1, experiment="mass-release-2")) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=1.7e9 + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))
    return path


def _mutate(data: bytes, draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["truncate", "flip", "splice", "magic", "append", "zero"]))
    n = len(data)
    if kind == "truncate":
        return data[: draw(st.integers(0, n - 1))]
    if kind == "flip":
        buf = bytearray(data)
        for pos in draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=4)):
            buf[pos] ^= 1 << draw(st.integers(0, 7))
        return bytes(buf)
    if kind == "splice":
        a = draw(st.integers(0, n - 1))
        junk = draw(st.binary(min_size=1, max_size=64))
        return data[:a] + junk + data[a + len(junk):]
    if kind == "magic":
        return data[:8]
    if kind == "append":
        return data + draw(st.binary(min_size=1, max_size=64))
    a = draw(st.integers(0, n - 1))
    return data[:a] + bytes(draw(st.integers(1, 4096))) + data[a:]


@st.composite
def damaged(draw: st.DrawFn, data: bytes) -> bytes:
    return _mutate(data, draw)


def _foreign_mcap(path: Path, payloads: list[bytes], encoding: str) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="fuzz")
        sid = w.register_schema("other.Frame", encoding, b'{"type": "object"}')
        cid = w.register_channel("/can/raw", "json", sid)
        other = w.register_channel("/signals/STRAIN", "json", sid)
        for i, p in enumerate(payloads):
            w.add_message(cid if i % 2 == 0 else other, log_time=i * 1000, data=p,
                          publish_time=i * 1000)
        w.finish()


READ_COMMANDS = [
    ["info"], ["info", "--json"], ["export", "-f", "candump"], ["export", "-f", "csv"],
    ["recover"],
]


@FUZZ
@given(data=st.data(), which=st.sampled_from(range(len(READ_COMMANDS))))
def test_damaged_recordings_give_a_clear_error_or_a_result(
    recording: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, which: int
) -> None:
    d = tmp_path_factory.mktemp("case")
    bad = d / "bad.mcap"
    bad.write_bytes(data.draw(damaged(recording.read_bytes())))
    cmd = READ_COMMANDS[which]
    if cmd[0] == "recover":
        argv = ["recover", str(bad), str(d / "out.mcap")]
    elif cmd[0] == "export":
        argv = [*cmd, str(bad), "-o", str(d / f"out.{cmd[-1]}")]
    else:
        argv = [*cmd, str(bad)]
    rc, text = run_cli(argv)
    if rc:
        assert "bad.mcap" in text, text  # the error names the file


@FUZZ
@given(payloads=st.lists(st.binary(max_size=80) | st.builds(
    lambda k, v: f'{{"{k}": {v}}}'.encode(), st.sampled_from(["id", "data", "timestamp_ns",
                                                             "x"]),
    st.sampled_from(["1", '"a"', "null", "[1, 2]", "1e999"])), min_size=0, max_size=6),
       encoding=st.sampled_from(["jsonschema", "protobuf", ""]),
       which=st.sampled_from(range(len(READ_COMMANDS))))
def test_foreign_mcap_files_are_refused_or_read(
    tmp_path_factory: pytest.TempPathFactory, payloads: list[bytes], encoding: str, which: int
) -> None:
    d = tmp_path_factory.mktemp("foreign")
    f = d / "foreign.mcap"
    _foreign_mcap(f, payloads, encoding)
    cmd = READ_COMMANDS[which]
    if cmd[0] == "recover":
        argv = ["recover", str(f), str(d / "out.mcap")]
    elif cmd[0] == "export":
        argv = [*cmd, str(f), "-o", str(d / f"out.{cmd[-1]}")]
    else:
        argv = [*cmd, str(f)]
    rc, text = run_cli(argv)
    if rc:
        assert "foreign.mcap" in text, text


# --------------------------------------------------------------------------- parameter files
def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


NUMBER_TOKENS = st.sampled_from(["nan", "inf", "-inf", "0", "-1", "1e-30", "1e300", "0.0",
                                 '"ten"', "true", "[1, 2]", "1e5", "-0.0"]) | st.floats(
    allow_nan=True, allow_infinity=True).map(_toml_float)

ASSIGN = re.compile(r"^(\s*[A-Za-z0-9_]+\s*=\s*)([^#\n]*?)(\s*(#.*)?)$", re.M)


@st.composite
def mutated_toml(draw: st.DrawFn, text: str) -> bytes:
    kind = draw(st.sampled_from(["value", "value", "value", "drop", "bytes", "unknown"]))
    lines = [m for m in ASSIGN.finditer(text)]
    if kind == "bytes":
        raw = bytearray(text.encode())
        pos = draw(st.integers(0, len(raw) - 1))
        raw[pos:pos + 1] = draw(st.sampled_from([b"\xff", b"\xc3", b"\x00", b"=", b"["]))
        return bytes(raw)
    m = draw(st.sampled_from(lines))
    if kind == "drop":
        return (text[: m.start()] + text[m.end():]).encode()
    if kind == "unknown":
        return (text[: m.start()] + "bogus_key_kgm2 = 1.0\n" + text[m.start():]).encode()
    token = draw(NUMBER_TOKENS)
    return (text[: m.start(2)] + token + text[m.end(2):]).encode()


def _load_mutated(tmp_path_factory: pytest.TempPathFactory, data: st.DataObject,
                  template: Path, loader: Callable[[Path], T]) -> T | None:
    """Load a mutated copy of ``template``; None when refused with a TwinError naming it."""
    f = tmp_path_factory.mktemp("toml") / template.name
    f.write_bytes(data.draw(mutated_toml(template.read_text())))
    try:
        with no_hang(loader.__name__):
            return loader(f)
    except TwinError as exc:
        assert template.name in str(exc), exc
        return None


@FUZZ
@given(data=st.data())
def test_parameter_files_load_sanely_or_name_the_problem(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    params = _load_mutated(tmp_path_factory, data, DEFAULT_RIG_PARAMS, load_rig_params)
    if params is None:
        return
    # accepted: then it is a model whose modes are physical (finite, positive, in range)
    system = build_rig(params)
    w2, _, _ = undamped_modes(np.asarray(system.inertia_kgm2), system.contact_stiffness(
        tuple(1 for _ in system.clearances)))
    hz = np.sqrt(w2) / (2 * np.pi)
    assert np.all(np.isfinite(hz)) and np.all(hz >= 0) and np.all(hz < 1e5), hz


@FUZZ
@given(data=st.data())
def test_calibration_files_load_or_name_the_problem(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    m = _load_mutated(tmp_path_factory, data, SENSORS_TOML, load_sensor_map)
    for ch in (m.channels.values() if m is not None else ()):
        assert math.isfinite(ch.gain_mv_per_rad) and ch.gain_mv_per_rad != 0
        assert math.isfinite(ch.offset_mv)


# --------------------------------------------------------------------------- DBC files
@st.composite
def mutated_dbc(draw: st.DrawFn, text: str) -> bytes:
    lines = text.splitlines(keepends=True)
    kind = draw(st.sampled_from(["drop", "number", "bytes", "dup"]))
    i = draw(st.integers(0, len(lines) - 1))
    if kind == "drop":
        del lines[i]
    elif kind == "dup":
        lines.insert(i, lines[i])
    elif kind == "number":
        nums = list(re.finditer(r"-?\d+(\.\d+)?", lines[i]))
        if nums:
            m = draw(st.sampled_from(nums))
            new = draw(st.sampled_from(["0", "-1", "64", "65", "99999999999", "1e400", "2048"]))
            lines[i] = lines[i][: m.start()] + new + lines[i][m.end():]
    else:
        raw = bytearray(lines[i].encode())
        if raw:
            raw[draw(st.integers(0, len(raw) - 1))] = draw(st.sampled_from(b"\xff\x00:;|@\""))
        return b"".join(x.encode() for x in lines[:i]) + bytes(raw) + b"".join(
            x.encode() for x in lines[i + 1:])
    return "".join(lines).encode()


@FUZZ
@given(data=st.data())
def test_dbc_files_load_and_decode_or_name_the_problem(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    f = tmp_path_factory.mktemp("dbc") / "rig.dbc"
    f.write_bytes(data.draw(mutated_dbc(DEFAULT_DBC.read_text())))
    try:
        with no_hang("load_dbc"):
            load_dbc(f)
            codec = Codec(f)
            for i in range(64):  # every id of the rig, with counters, and junk
                arb = (0x110, 0x120, 0x300, 0x7FF)[i % 4]
                codec.decode(arb, bytes([i % 256] * (8 - i % 3)), 1_700_000_000_000_000_000
                             + i * 500_000)
    except DaqError as exc:
        assert "rig.dbc" in str(exc), exc


def _chunk_payload_spans(path: Path) -> list[tuple[int, int]]:
    """Byte spans of every chunk's compressed records (what its CRC and decompression cover)."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans = []
    for ci in summary.chunk_indexes:
        assert ci.compression == "zstd", ci.compression  # what _same_records decompresses
        # opcode, record length, start/end time, uncompressed size, CRC, compression, data length
        head = 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8
        spans.append((ci.chunk_start_offset + head, ci.chunk_start_offset + ci.chunk_length))
    return spans


@FUZZ
@given(data=st.data())
def test_a_flipped_bit_in_any_chunk_is_reported_with_its_time_span(
    recording: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    spans = _chunk_payload_spans(recording)
    a, b = data.draw(st.sampled_from(spans))
    pos = data.draw(st.integers(a, b - 1))
    buf = bytearray(recording.read_bytes())
    buf[pos] ^= 1 << data.draw(st.integers(0, 7))
    bad = tmp_path_factory.mktemp("flip") / "flipped.mcap"
    bad.write_bytes(bytes(buf))
    rc, text = run_cli(["info", "--verify", str(bad)])
    if _same_records(recording.read_bytes()[a:b], bytes(buf[a:b])):
        # some bits of a zstd stream are unused: the flip changed no record, the file is intact
        assert rc == 0 and "all intact" in text, text
        return
    assert rc == 1, text  # a silent "all is well" would be a wrong result
    assert "DAMAGED" in text and "damaged chunk at byte" in text, text


def _same_records(original: bytes, flipped: bytes) -> bool:
    """Whether the flipped chunk payload still decompresses to the original records."""
    import zstandard

    # one-shot, as a reader decompresses a chunk: the whole frame must decode
    want = zstandard.ZstdDecompressor().decompressobj().decompress(original)
    try:
        got = zstandard.ZstdDecompressor().decompress(flipped, max_output_size=len(want))
    except zstandard.ZstdError:
        return False
    return bool(got == want)


# --------------------------------------------------------------------------- CLI numbers
def _parsers() -> dict[str, argparse.ArgumentParser]:
    out = {}
    for name, (module_name, _) in cli.COMMANDS.items():
        module = importlib.import_module(module_name)
        out[name] = module.build_parser()  # every command names its parser the same
    return out


PARSERS = _parsers()
NUMERIC = [(name, a) for name, p in PARSERS.items() for a in p._actions
           if a.option_strings and a.type is not None and a.nargs is None
           and a.type not in (str, Path) and not isinstance(a.type, type(Path))
           and getattr(a.type, "__name__", "") not in ("Path", "str", "parse_state")]


def _minimal_argv(parser: argparse.ArgumentParser, skip: argparse.Action) -> list[str]:
    argv: list[str] = []
    for a in parser._actions:
        if a is skip or isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings and a.nargs not in ("?", "*"):
            argv += [str(a.choices[0]) if a.choices else "x.mcap"] * (
                a.nargs if isinstance(a.nargs, int) else 1)
        elif a.option_strings and a.required:
            argv += [a.option_strings[0], str(sorted(a.choices)[0]) if a.choices else "x"]
    return argv


NUMBER_TEXT = st.sampled_from(["nan", "-nan", "inf", "-inf", "1e999", "-1e999", "0", "-0",
                               "-1", "1e-320", "", "x", "0x10", "1_0", " 5", "١", "+inf",
                               "9" * 400]) | st.floats().map(repr) | st.integers().map(str)


def test_every_numeric_option_is_fuzzed() -> None:
    assert len(NUMERIC) >= 30, [f"{n} {a.option_strings[0]}" for n, a in NUMERIC]


@FUZZ
@given(which=st.sampled_from(range(len(NUMERIC))), text=NUMBER_TEXT)
def test_command_line_numbers_are_finite_or_refused_naming_the_option(
    which: int, text: str
) -> None:
    name, action = NUMERIC[which]
    parser = PARSERS[name]
    argv = [*_minimal_argv(parser, action), f"{action.option_strings[0]}={text}"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:
            assert exc.code == 2
            assert action.option_strings[0] in err.getvalue() or any(
                o in err.getvalue() for o in action.option_strings), err.getvalue()
            assert "Traceback" not in err.getvalue()
            return
    value = getattr(args, action.dest)
    values = value if isinstance(value, list | tuple) else [value]
    for v in values:
        if isinstance(v, int):
            assert abs(v) < 2**63, (name, action.option_strings, text, v)  # fits an int64
        elif isinstance(v, float):
            assert math.isfinite(v), (name, action.option_strings, text, v)
