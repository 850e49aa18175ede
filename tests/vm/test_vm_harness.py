"""tools/vcan-vm itself, from the same single VM boot: kernel, vcan0, paths, exit code, output."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from tests.vm.conftest import REPO, WRAPPER_EXIT, VmRun

pytestmark = pytest.mark.vm


def _kernels_with_modules() -> set[str]:
    return {p.name.removeprefix("vmlinuz-") for p in Path("/boot").glob("vmlinuz-*")
            if (Path("/lib/modules") / p.name.removeprefix("vmlinuz-") / "modules.dep").is_file()}


def test_command_ran_in_the_vm_with_vcan0(vm_run: VmRun) -> None:
    facts = vm_run.facts
    assert facts["kernel"] in _kernels_with_modules()
    assert facts["hostname"] == "vcan-vm"
    assert facts["proc_net_can"], "no /proc/net/can: CAN core not loaded"
    link = facts["vcan0"]
    assert re.search(r"vcan0: <[^>]*\bUP\b", link), link
    assert "link/can" in link and "\n    vcan " in link, link
    # same paths as on the host: the repository as cwd, the same interpreter
    assert facts["cwd"] == str(REPO)
    assert facts["python"] == sys.executable


def test_exit_code_and_both_streams_come_back(vm_run: VmRun) -> None:
    assert vm_run.returncode == WRAPPER_EXIT
    assert "vm-stdout-marker" in vm_run.stdout and "vm-stdout-marker" not in vm_run.stderr
    assert "vm-stderr-marker" in vm_run.stderr and "vm-stderr-marker" not in vm_run.stdout
    assert "vm_driver: done" in vm_run.stdout
    timing = re.search(r"vcan-vm: boot ([\d.]+) s, command ([\d.]+) s", vm_run.stderr)
    assert timing, vm_run.stderr[-2000:]
    print(f"\nVM boot {timing[1]} s, driver {timing[2]} s, fixture wall {vm_run.wall_s:.1f} s")
