"""One QEMU boot for the whole VM group: run tests/vm/vm_driver.py inside tools/vcan-vm.

The session fixture ``vm_run`` boots the VM once; the driver runs every scenario on the real
kernel SocketCAN stack and leaves its evidence in a host directory; each test then asserts on
one scenario's evidence. Without QEMU / a kernel with CAN modules the tests are skipped with
the reason ``tools/vcan-vm --check`` gives.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
VCAN_VM = REPO / "tools" / "vcan-vm"
DRIVER = Path(__file__).resolve().parent / "vm_driver.py"
# The driver exits 0; the wrapper then exits with this code, which proves that tools/vcan-vm
# hands back the command's own exit code (and that the driver ran to its end).
WRAPPER_EXIT = 42
# A guard against a hung VM, not a speed figure: one boot runs every scenario in about 100-400 s
# under TCG (docs/vm-tests.md), several times that on a machine loaded with other work.
VM_TIMEOUT_S = 1500.0


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The first VM test's setup boots the VM: give the VM tests the VM's time, not the suite's
    per-test timeout."""
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.timeout(VM_TIMEOUT_S + 120))


@dataclass(frozen=True)
class Scenario:
    name: str
    dir: Path
    result: dict[str, Any]

    def path(self, key: str) -> Path:
        return self.dir / str(self.result[key])


@dataclass(frozen=True)
class VmRun:
    out: Path
    returncode: int
    stdout: str
    stderr: str
    wall_s: float

    @property
    def facts(self) -> dict[str, Any]:
        data: dict[str, Any] = json.loads((self.out / "facts.json").read_text())
        return data

    def scenario(self, name: str) -> Scenario:
        """The evidence of one scenario; skips or fails the calling test as the driver says."""
        file = self.out / name / "result.json"
        if not file.is_file():
            pytest.fail(f"VM scenario {name!r} left no result ({file}); driver output:\n"
                        f"{self.stdout[-3000:]}\n{self.stderr[-3000:]}")
        result = json.loads(file.read_text())
        if result["status"] == "skipped":
            pytest.skip(f"VM scenario {name!r}: {result['reason']}")
        if result["status"] != "ok":
            pytest.fail(f"VM scenario {name!r} failed inside the VM:\n{result.get('error')}")
        return Scenario(name, self.out / name, result)


def vm_unavailable() -> str | None:
    """Why the VM cannot run here, or None (also builds/refreshes the cached initramfs)."""
    if os.uname().nodename == "vcan-vm":
        return "already inside tools/vcan-vm (no nested VM)"
    proc = subprocess.run([sys.executable, str(VCAN_VM), "--check"], capture_output=True,
                          text=True, check=False, timeout=120)
    if proc.returncode == 0:
        return None
    return (proc.stderr.strip() or proc.stdout.strip()).replace("vcan-vm: error: ", "")


@pytest.fixture(scope="session")
def vm_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VmRun]:
    reason = vm_unavailable()
    if reason is not None:
        pytest.skip(f"QEMU SocketCAN VM unavailable: {reason}")
    out = tmp_path_factory.mktemp("vm")
    script = (f'"$0" {DRIVER} {out} || exit $?; echo vm-stdout-marker; '
              f"echo vm-stderr-marker >&2; exit {WRAPPER_EXIT}")
    argv = [sys.executable, str(VCAN_VM), "--timeout", str(VM_TIMEOUT_S), "--timing",
            "--share", str(out), "--cwd", str(REPO), "--",
            "sh", "-c", script, sys.executable]
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, check=False,
                          timeout=VM_TIMEOUT_S + 60)
    run = VmRun(out, proc.returncode, proc.stdout, proc.stderr, time.monotonic() - t0)
    (out / "vm-stdout.txt").write_text(proc.stdout)
    (out / "vm-stderr.txt").write_text(proc.stderr)
    if proc.returncode not in (0, WRAPPER_EXIT):
        pytest.fail(f"tools/vcan-vm exited {proc.returncode}:\n{proc.stdout[-3000:]}\n"
                    f"{proc.stderr[-3000:]}")
    yield run
