"""In-VM scenario driver for the real-SocketCAN tests (run by tests/vm/conftest.py).

    tools/vcan-vm -- python tests/vm/vm_driver.py OUTDIR [SCENARIO ...]

Runs inside the QEMU VM (``vcan0`` up). Every scenario writes ``OUTDIR/<name>/result.json``
plus its artifacts (MCAP files, candump logs, the CLI's stdout/stderr); the host-side tests
assert on them. This script only *produces* evidence; it judges nothing.

Python imports cost seconds under TCG, so the rigtwin CLI modules are imported once here and
each ``rigtwin record/play/emulate`` process is a fork of this one calling the command's
``main(argv)``: separate processes (own socket, own signals) without a second interpreter start.
can-utils (candump, cangen, cansend) are the independent reference.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

T_START = time.monotonic()
REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))  # the tree this script belongs to, not whatever is installed

# Imported before any fork, so the children start at once.
import daq.bus  # noqa: E402  (imported lazily by the commands; pay for it once here)
import daq.play  # noqa: E402
import daq.recorder  # noqa: E402, F401
import emulator.rig  # noqa: E402, F401
import twin.live.worker  # noqa: E402, F401  (rigtwin live: the twin and its thread)
from rigtwin.commands import emulate as emulate_cmd  # noqa: E402
from rigtwin.commands import live as live_cmd  # noqa: E402
from rigtwin.commands import play as play_cmd  # noqa: E402
from rigtwin.commands import record as record_cmd  # noqa: E402

IMPORT_S = time.monotonic() - T_START
CHANNEL = "vcan0"
BUS = ["-i", "socketcan", "-c", CHANNEL]
Main = Callable[[Sequence[str] | None], int]


_LIVE: list[Any] = []  # children and candumps of the running scenario, killed after it


class ScenarioSkip(Exception):
    """The scenario cannot run here; the reason goes into result.json."""


# ---------------------------------------------------------------------------- processes
class Child:
    """A forked process running one rigtwin command's ``main(argv)``."""

    def __init__(self, name: str, main: Main, argv: Sequence[str], workdir: Path) -> None:
        self.name = name
        self.argv = list(argv)
        self.stdout = workdir / f"{name}.stdout"
        self.stderr = workdir / f"{name}.stderr"
        self.returncode: int | None = None
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # child
            code = 99
            try:
                out = os.open(self.stdout, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                err = os.open(self.stderr, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                os.dup2(out, 1)
                os.dup2(err, 2)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                code = int(main(self.argv))
            except SystemExit as exc:  # argparse errors
                code = exc.code if isinstance(exc.code, int) else 2
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        self.pid = pid
        _LIVE.append(self)

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while self.poll() is None:
            if time.monotonic() > deadline:
                self.kill()
                raise TimeoutError(f"{self.name} did not finish within {timeout_s:g} s")
            time.sleep(0.05)
        assert self.returncode is not None
        return self.returncode

    def signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGINT (what Ctrl-C sends) and wait."""
        self.signal(signal.SIGINT)
        return self.wait(timeout_s)

    def kill(self) -> None:
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
            self.returncode = -9

    def report(self) -> dict[str, Any]:
        return {"argv": self.argv, "returncode": self.returncode,
                "stdout": _read(self.stdout), "stderr": _read(self.stderr)[-4000:]}


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def sh(*cmd: str, timeout_s: float = 60.0) -> str:
    """Run a can-utils / iproute2 command; its failure is the scenario's failure."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()}")
    return proc.stdout


def receivers(channel: str = CHANNEL) -> int:
    """Raw CAN sockets currently bound to ``channel`` (kernel receive lists)."""
    text = Path("/proc/net/can/rcvlist_all").read_text()
    return sum(1 for line in text.splitlines() if re.match(rf"\s+{channel}\s", line))


def wait_receivers(n: int, timeout_s: float = 60.0, children: Sequence[Child] = ()) -> None:
    """Block until ``n`` sockets listen on vcan0, so nothing is sent into the void."""
    deadline = time.monotonic() + timeout_s
    while receivers() < n:
        for c in children:
            if c.poll() is not None:
                raise RuntimeError(f"{c.name} exited {c.returncode} before listening: "
                                   f"{_read(c.stderr)[-2000:]}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"only {receivers()} of {n} receivers on {CHANNEL} "
                               f"after {timeout_s:g} s")
        time.sleep(0.05)


_PROGRESS = re.compile(r"^\s*[\d.]+ s\s+(\d+) frames", re.M)


def recorded_frames(child: Child) -> int:
    """Frames the recorder reported in its last progress line (one per second)."""
    counts = _PROGRESS.findall(_read(child.stderr))
    return int(counts[-1]) if counts else 0


def wait_frames(child: Child, at_least: int | None = None, timeout_s: float = 60.0) -> int:
    """Wait until the recorder has received ``at_least`` frames, or (None) until its count
    stops changing between two progress lines; returns the count."""
    deadline = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < deadline:
        if child.poll() is not None:
            raise RuntimeError(f"{child.name} exited {child.returncode}: "
                               f"{_read(child.stderr)[-2000:]}")
        n = recorded_frames(child)
        if (at_least is not None and n >= at_least) or (at_least is None and n == last):
            return n
        last = n
        time.sleep(1.05 if at_least is None else 0.1)
    return recorded_frames(child)


class Candump:
    """``candump -L`` (the ``-l`` log-file format, on stdout) as the independent reference.

    Line-buffered (stdbuf -oL), so the driver can see how far it is: under TCG candump may lag
    behind the bus, and a SIGINT before it drained its socket queue would lose the backlog.
    """

    def __init__(self, workdir: Path, extra: Sequence[str] = ()) -> None:
        self.out = workdir / "candump.log"
        # -r: a large socket buffer, so the reference itself does not drop under TCG load
        self.argv = ["stdbuf", "-oL", "candump", "-L", "-r", str(8 * 1024 * 1024), *extra,
                     CHANNEL]
        with open(self.out, "wb") as f:
            self.proc = subprocess.Popen(self.argv, cwd=workdir, stdout=f,
                                         stderr=subprocess.PIPE)
        _LIVE.append(self)

    def lines(self) -> int:
        with open(self.out, "rb") as f:
            return f.read().count(b"\n")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def stop(self, expect: int | None = None, timeout_s: float = 30.0) -> Path:
        """Let candump drain (``expect`` frames logged, or no growth for 1 s), then SIGINT."""
        deadline = time.monotonic() + timeout_s
        last = -1
        while time.monotonic() < deadline and self.proc.poll() is None:
            n = self.lines()
            if (expect is not None and n >= expect) or (expect is None and n == last):
                break
            last = n
            time.sleep(0.1 if expect is not None else 1.0)
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=20)
        if self.proc.returncode not in (0, -signal.SIGINT, 130):
            raise RuntimeError(f"candump exited {self.proc.returncode}: {err.decode()}")
        return self.out


def _json_field(text: str, key: str) -> int | None:
    try:
        return int(json.loads(text)[key])
    except (ValueError, KeyError, TypeError):
        return None


# ---------------------------------------------------------------------------- scenarios
def scenario_record(d: Path) -> dict[str, Any]:
    """(a) cangen/cansend -> rigtwin record, with candump logging the same traffic."""
    base = receivers()
    dump = Candump(d)
    rec = Child("record", record_cmd.main, [*BUS, "-o", str(d / "rec.mcap")], d)
    wait_receivers(base + 2, children=[rec])
    # Hand-picked frames: standard, extended, empty, remote, a DBC id with a wrong length.
    singles = ["123#DEADBEEF", "1ABCDEF0#0102030405060708", "7FF#", "321#R", "110#0102",
               "000#00", "1FFFFFFF#FF"]
    for s in singles:
        sh("cansend", CHANNEL, s)
    gens = [
        ["-g", "2", "-n", "600", "-I", "r", "-L", "r", "-D", "r"],         # random std frames
        ["-g", "2", "-n", "300", "-e", "-I", "r", "-L", "r", "-D", "r"],   # random extended
        ["-g", "2", "-n", "100", "-I", "120", "-L", "8", "-D", "i"],        # a rig id
    ]
    for g in gens:
        sh("cangen", CHANNEL, "-p", "100", *g)
    sent = len(singles) + sum(int(g[g.index("-n") + 1]) for g in gens)
    wait_frames(rec, sent)
    time.sleep(0.3)
    rec.stop()
    log = dump.stop(sent)
    return {"sent": sent, "singles": singles, "cangen": gens, "candump_log": log.name,
            "mcap": "rec.mcap", "record": rec.report()}


def scenario_play(d: Path, out: Path) -> dict[str, Any]:
    """(b) rigtwin play of (a)'s recording -> candump -L."""
    src = out / "record" / "rec.mcap"
    if not src.is_file():
        raise ScenarioSkip(f"no input: scenario 'record' did not produce {src}")
    base = receivers()
    dump = Candump(d)
    wait_receivers(base + 1)
    play = Child("play", play_cmd.main, [str(src), *BUS, "--json"], d)
    play.wait(120)
    log = dump.stop(_json_field(_read(play.stdout), "frames_sent"))
    return {"input": str(src.relative_to(out)), "candump_log": log.name, "play": play.report()}


def scenario_trigger(d: Path) -> dict[str, Any]:
    """(c) rigtwin emulate at 0.05x rate -> rigtwin record --trigger release over vcan0.

    0.05x = 203 frames/s: at 0.1x (405 frames/s) the emulator fell up to 2 s behind its
    schedule under TCG on a shared 2-core host; the trigger logic does not care about the rate.
    """
    scale, emu_pre, emu_post = 0.05, 0.3, 0.15    # test seconds; x20 on the wall clock
    rec_pre, rec_post = 2.0, 1.5                  # wall seconds (the recorder's clock)
    rates = {"STRAIN": 2000 * scale, "ACCEL": 2000 * scale, "RIG_STATUS": 50 * scale}
    base = receivers()
    dump = Candump(d)
    rec = Child("record", record_cmd.main,
                [*BUS, "-o", str(d / "trig.mcap"), "--trigger", "release", "--pre", str(rec_pre),
                 "--post", str(rec_post), "--max-triggers", "1", "--mode", "single",
                 *(a for k, v in rates.items() for a in ("--sample-rate", f"{k}={v:g}"))], d)
    wait_receivers(base + 2, children=[rec])
    emu = Child("emulate", emulate_cmd.main,
                [*BUS, "--experiment", "mass-release-2", "--seed", "3", "--pre", str(emu_pre),
                 "--post", str(emu_post), "--rate-scale", str(scale), "--json"], d)
    emu_code = emu.wait(180)
    rec_code = rec.wait(60)
    log = dump.stop(_json_field(_read(emu.stdout), "frames_sent"))
    return {"rate_scale": scale, "emu_pre_s": emu_pre, "emu_post_s": emu_post,
            "rec_pre_s": rec_pre, "rec_post_s": rec_post, "sample_rates_hz": rates,
            "mcap": "trig.mcap", "candump_log": log.name, "emulate_returncode": emu_code,
            "record_returncode": rec_code, "emulate": emu.report(), "record": rec.report()}


def scenario_stop(d: Path) -> dict[str, Any]:
    """SIGINT while the recorder lags a sender faster than it (cangen -g 0 burst): every frame
    received before the stop must be in the file; candump (big buffer) is the ground truth.

    4000 frames: the recorder's 8 MiB socket buffer holds ~5100 CAN frames (measured: 5120 of a
    6000 burst, the rest dropped by the kernel while it was stopped, counted as rx overflows)."""
    n = 4000
    base = receivers()
    dump = Candump(d)
    rec = Child("record", record_cmd.main, [*BUS, "-o", str(d / "stop.mcap")], d)
    wait_receivers(base + 2, children=[rec])
    # a few frames first: once they are counted the recorder is in its loop, with its handlers
    sh("cangen", CHANNEL, "-g", "10", "-n", "10", "-I", "7C1", "-L", "8", "-D", "i")
    wait_frames(rec, 10)
    # stopped (SIGSTOP) while the burst is queued in its socket, then SIGINT and SIGCONT: the
    # whole burst arrived before the stop and is still unread, the case that lost 729 of 1500
    rec.signal(signal.SIGSTOP)
    sh("cangen", CHANNEL, "-g", "0", "-n", str(n), "-I", "7C0", "-L", "8", "-D", "i")
    log = dump.stop(n + 10)
    t_stop = time.time_ns()
    rec.signal(signal.SIGINT)
    rec.signal(signal.SIGCONT)
    code = rec.wait(120)
    return {"burst": n, "id": 0x7C0, "t_stop_ns": t_stop, "mcap": "stop.mcap",
            "candump_log": log.name, "record_returncode": code, "record": rec.report()}


def scenario_link(d: Path) -> dict[str, Any]:
    """(d) ip link set vcan0 down / up in the middle of a recording."""
    base = receivers()
    dump = Candump(d, ["-D"])  # -D: candump keeps going over the down time
    rec = Child("record", record_cmd.main, [*BUS, "-o", str(d / "link.mcap")], d)
    wait_receivers(base + 2, children=[rec])
    n = 250
    sh("cangen", CHANNEL, "-p", "100", "-g", "4", "-n", str(n), "-I", "7A0", "-L", "8", "-D", "i")
    wait_frames(rec, n)
    t_down = time.time_ns()
    sh("ip", "link", "set", CHANNEL, "down")
    time.sleep(1.5)
    t_up_start = time.time_ns()
    sh("ip", "link", "set", CHANNEL, "up")
    t_up = time.time_ns()
    time.sleep(1.0)  # the recorder polls the link state while it is down
    sh("cangen", CHANNEL, "-p", "100", "-g", "4", "-n", str(n), "-I", "7A1", "-L", "8", "-D", "i")
    wait_frames(rec, 2 * n)
    time.sleep(0.3)
    rec.stop()
    log = dump.stop(2 * n)
    return {"frames_per_phase": n, "ids": [0x7A0, 0x7A1], "t_down_ns": t_down, "t_up_ns": t_up,
            "t_up_start_ns": t_up_start,
            "mcap": "link.mcap", "candump_log": log.name, "record": rec.report()}


def scenario_live(d: Path) -> dict[str, Any]:
    """(f) rigtwin emulate at 0.05x -> rigtwin live (recorder + twin + .rrd) over vcan0.

    The same emulated test as (c), so the host's cached plan serves both; the twin runs the
    numpy loop of the exact solver (numba would compile its kernel anew for the VM's CPU) on a
    thread (a spawned twin process would pay the imports again under TCG). rerun is imported
    by the live child itself, after the fork: it starts threads at import.
    """
    scale, emu_pre, emu_post = 0.05, 0.3, 0.15
    rec_pre, rec_post = 2.0, 1.5
    rates = {"STRAIN": 2000 * scale, "ACCEL": 2000 * scale, "RIG_STATUS": 50 * scale}
    base = receivers()
    live = Child("live", live_cmd.main,
                 [*BUS, "-o", str(d / "live.mcap"), "--rrd", str(d / "live.rrd"),
                  "--pre", str(rec_pre), "--post", str(rec_post), "--max-triggers", "1",
                  "--duration", "120", "--backend", "numpy", "--twin-in", "thread",
                  "--sim-out", str(d / "sim.npz"),
                  "--summary-json", str(d / "summary.json"), "-q",
                  *(a for k, v in rates.items() for a in ("--sample-rate", f"{k}={v:g}"))], d)
    wait_receivers(base + 1, timeout_s=120, children=[live])
    emu = Child("emulate", emulate_cmd.main,
                [*BUS, "--experiment", "mass-release-2", "--seed", "3", "--pre", str(emu_pre),
                 "--post", str(emu_post), "--rate-scale", str(scale), "--json"], d)
    emu_code = emu.wait(180)
    live_code = live.wait(120)
    return {"rate_scale": scale, "sample_rates_hz": rates, "mcap": "live.mcap",
            "rrd": "live.rrd", "sim": "sim.npz", "summary": "summary.json",
            "emulate_returncode": emu_code, "live_returncode": live_code,
            "emulate": emu.report(), "live": live.report()}


def _wait_stopped(child: Child, timeout_s: float = 10.0) -> None:
    """SIGSTOP is asynchronous: wait until the kernel shows the process stopped ('T')."""
    deadline = time.monotonic() + timeout_s
    while Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "T":
        if time.monotonic() > deadline:
            raise TimeoutError(f"{child.name} did not stop")
        time.sleep(0.01)


def scenario_overflow(d: Path) -> dict[str, Any]:
    """(e) SO_RXQ_OVFL: flood vcan0 while two recorders are stopped (SIGSTOP), then resume.

    ``small`` keeps the kernel's default socket buffer (--rcvbuf 0) and must count what the
    kernel dropped; ``big`` uses the recorder's default (large) buffer and must lose nothing.
    """
    base = receivers()
    recs = {name: Child(name, record_cmd.main, [*BUS, "-o", str(d / f"{name}.mcap"), *extra], d)
            for name, extra in (("small", ["--rcvbuf", "0"]), ("big", []))}
    wait_receivers(base + 2, children=list(recs.values()))
    rmem = int(Path("/proc/sys/net/core/rmem_default").read_text())
    flood, tail = 3000, 20
    for rec in recs.values():
        rec.signal(signal.SIGSTOP)
    try:
        for rec in recs.values():
            _wait_stopped(rec)
        sh("cangen", CHANNEL, "-p", "100", "-g", "0", "-n", str(flood), "-I", "7B0", "-L", "8",
           "-D", "i")
    finally:
        for rec in recs.values():
            rec.signal(signal.SIGCONT)
    time.sleep(2.5)  # at least one progress line after the recorders resumed
    queued = {name: wait_frames(rec) for name, rec in recs.items()}
    # frames after the flood carry the kernel's final drop count in their ancillary data
    sh("cangen", CHANNEL, "-p", "100", "-g", "10", "-n", str(tail), "-I", "7B1", "-L", "8",
       "-D", "i")
    for name, rec in recs.items():
        wait_frames(rec, queued[name] + tail)
    time.sleep(0.3)
    for rec in recs.values():
        rec.stop()
    return {"flood": flood, "tail": tail, "queued_seen": queued, "ids": [0x7B0, 0x7B1],
            "rmem_default": rmem, "mcap": {name: f"{name}.mcap" for name in recs},
            "record": {name: rec.report() for name, rec in recs.items()}}


# Unit tests elsewhere in the suite that need a real vcan0 (they skip on the host).
IN_VM_PYTEST = ["tests/daq/test_bus.py", "-k", "socketcan"]


def _pytest_main(argv: Sequence[str] | None) -> int:
    import pytest

    return int(pytest.main(list(argv or [])))


def scenario_pytest(d: Path) -> dict[str, Any]:
    """The suite's own vcan0-only tests, run here so that they do not skip in CI."""
    junit = d / "junit.xml"
    argv = ["-q", "-p", "no:cacheprovider", "-o", "addopts=", f"--junitxml={junit}",
            "--rootdir", str(REPO), *IN_VM_PYTEST]
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        child = Child("pytest", _pytest_main, argv, d)
    finally:
        os.chdir(cwd)
    code = child.wait(240)
    return {"argv": argv, "returncode": code, "junit": junit.name, "pytest": child.report()}


SCENARIOS: dict[str, Callable[[Path, Path], dict[str, Any]]] = {
    "record": lambda d, out: scenario_record(d),
    "play": scenario_play,
    "trigger": lambda d, out: scenario_trigger(d),
    "link": lambda d, out: scenario_link(d),
    "stop": lambda d, out: scenario_stop(d),
    "overflow": lambda d, out: scenario_overflow(d),
    "pytest": lambda d, out: scenario_pytest(d),
    "live": lambda d, out: scenario_live(d),
}


def _facts() -> dict[str, Any]:
    link = subprocess.run(["ip", "-details", "link", "show", CHANNEL], capture_output=True,
                          text=True, check=False).stdout
    return {"kernel": os.uname().release, "hostname": os.uname().nodename, "cwd": os.getcwd(),
            "python": sys.executable, "virtual_env": os.environ.get("VIRTUAL_ENV", ""),
            "vcan0": link, "proc_net_can": os.path.isdir("/proc/net/can"),
            "import_s": IMPORT_S}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print("usage: vm_driver.py OUTDIR [SCENARIO ...]", file=sys.stderr)
        return 2
    out = Path(args[0]).resolve()
    names = args[1:] or list(SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        print(f"vm_driver: unknown scenario(s) {unknown}; known: {list(SCENARIOS)}",
              file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "facts.json").write_text(json.dumps(_facts(), indent=2))
    print(f"vm_driver: imports {IMPORT_S:.1f} s; running {', '.join(names)}", flush=True)
    for name in names:
        d = out / name
        d.mkdir(exist_ok=True)
        t0 = time.monotonic()
        result: dict[str, Any] = {"scenario": name}
        try:
            result.update(SCENARIOS[name](d, out))
            result["status"] = "ok"
        except ScenarioSkip as exc:
            result.update(status="skipped", reason=str(exc))
        except Exception:
            result.update(status="error", error=traceback.format_exc())
        for proc in _LIVE:
            proc.kill()
        _LIVE.clear()
        result["wall_s"] = time.monotonic() - t0
        (d / "result.json").write_text(json.dumps(result, indent=2))
        print(f"vm_driver: {name}: {result['status']} in {result['wall_s']:.1f} s", flush=True)
        if receivers() != 0:  # a stuck child would disturb the next scenario
            print(f"vm_driver: warning: {receivers()} sockets still on {CHANNEL}", flush=True)
    print(f"vm_driver: done in {time.monotonic() - T_START:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
