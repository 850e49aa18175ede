"""tools/vcan-vm without booting a VM: kernel choice, module order, initramfs, clear errors."""

from __future__ import annotations

import gzip
import lzma
import os
import shutil
import subprocess
import sys
from importlib.machinery import SourceFileLoader
from importlib.util import module_from_spec, spec_from_loader
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "vcan-vm"


def _load_tool() -> ModuleType:
    loader = SourceFileLoader("vcan_vm", str(TOOL))
    spec = spec_from_loader("vcan_vm", loader)
    assert spec is not None
    module = module_from_spec(spec)
    sys.modules["vcan_vm"] = module  # dataclasses look their module up
    loader.exec_module(module)
    return module


vm = _load_tool()

# A cut-down modules.dep in the format depmod writes (deepest dependency last).
MODULES_DEP = """\
kernel/drivers/virtio/virtio.ko.xz:
kernel/drivers/virtio/virtio_ring.ko.xz:
kernel/drivers/virtio/virtio_pci_legacy_dev.ko.xz:
kernel/drivers/virtio/virtio_pci_modern_dev.ko.xz:
kernel/drivers/virtio/virtio_pci.ko.xz: kernel/drivers/virtio/virtio_pci_legacy_dev.ko.xz \
kernel/drivers/virtio/virtio_pci_modern_dev.ko.xz kernel/drivers/virtio/virtio.ko.xz \
kernel/drivers/virtio/virtio_ring.ko.xz
kernel/fs/fscache/fscache.ko.gz:
kernel/net/9p/9pnet.ko:
kernel/net/9p/9pnet_virtio.ko: kernel/net/9p/9pnet.ko kernel/drivers/virtio/virtio.ko.xz \
kernel/drivers/virtio/virtio_ring.ko.xz
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/fscache/fscache.ko.gz
kernel/net/can/can.ko.zst:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko.zst
kernel/net/can/can-bcm.ko: kernel/net/can/can.ko.zst
kernel/drivers/net/can/dev/can-dev.ko:
kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko
"""


def _fake_kernel(root: Path, version: str = "6.1.0-99-amd64", dep: str = MODULES_DEP,
                 builtin: str = "kernel/fs/netfs/netfs.ko\n") -> Any:
    boot, mods = root / "boot", root / "lib" / "modules" / version
    boot.mkdir(parents=True, exist_ok=True)
    (boot / f"vmlinuz-{version}").write_bytes(b"not a real kernel " + version.encode())
    mods.mkdir(parents=True)
    (mods / "modules.dep").write_text(dep)
    (mods / "modules.builtin").write_text(builtin)
    for line in dep.replace("\\\n", " ").splitlines():
        path = line.split(":")[0]
        body = f"ELF module {path}".encode()
        target = mods / path
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.endswith(".xz"):
            target.write_bytes(lzma.compress(body, format=lzma.FORMAT_XZ))
        elif path.endswith(".gz"):
            target.write_bytes(gzip.compress(body))
        elif path.endswith(".zst"):
            if shutil.which("zstd") is None:
                pytest.skip("zstd not installed")
            target.write_bytes(subprocess.run(["zstd", "-q", "-c"], input=body,
                                              capture_output=True, check=True).stdout)
        else:
            target.write_bytes(body)
    return vm.find_kernel(None, boot_dir=boot, modules_root=root / "lib" / "modules")


def _newc_files(archive: bytes) -> dict[str, bytes]:
    """Regular files and symlinks of a gzip'ed newc cpio archive (what the kernel unpacks)."""
    out: dict[str, bytes] = {}
    data, pos = gzip.decompress(archive), 0
    while True:
        assert data[pos:pos + 6] == b"070701", f"bad cpio magic at {pos}"
        fields = [int(data[pos + 6 + 8 * i: pos + 14 + 8 * i], 16) for i in range(13)]
        mode, filesize, namesize = fields[1], fields[6], fields[11]
        name = data[pos + 110: pos + 110 + namesize - 1].decode()
        pos = (pos + 110 + namesize + 3) & ~3
        body = data[pos: pos + filesize]
        pos = (pos + filesize + 3) & ~3
        if name == "TRAILER!!!":
            return out
        if mode & 0o170000 in (0o100000, 0o120000):
            out[name] = body


def test_picks_the_kernel_that_has_modules(tmp_path: Path) -> None:
    _fake_kernel(tmp_path, "6.1.0-99-amd64")
    (tmp_path / "boot" / "vmlinuz-6.18.44-host").write_bytes(b"host kernel, no modules")
    k = vm.find_kernel(None, boot_dir=tmp_path / "boot", modules_root=tmp_path / "lib/modules")
    assert k.version == "6.1.0-99-amd64"


def test_newest_kernel_with_modules_wins(tmp_path: Path) -> None:
    _fake_kernel(tmp_path, "6.1.0-9-amd64")
    _fake_kernel(tmp_path, "6.1.0-10-amd64")  # numerically newer, lexically older
    k = vm.find_kernel(None, boot_dir=tmp_path / "boot", modules_root=tmp_path / "lib/modules")
    assert k.version == "6.1.0-10-amd64"


def test_no_kernel_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "boot").mkdir()
    with pytest.raises(vm.VmError, match="apt-get install linux-image-amd64"):
        vm.find_kernel(None, boot_dir=tmp_path / "boot", modules_root=tmp_path)


def test_modules_load_after_their_dependencies(tmp_path: Path) -> None:
    order = vm.resolve_modules(_fake_kernel(tmp_path))
    names = [vm._module_name(p) for p in order]
    assert len(names) == len(set(names))
    assert "netfs" not in names  # built in: nothing to load
    dep_lines = MODULES_DEP.replace("\\\n", " ").splitlines()
    for line in dep_lines:
        mod, deps = line.split(":")
        for dep in deps.split():
            assert order.index(dep) < order.index(mod), f"{dep} must load before {mod}"
    assert names[-1] == "vcan"


def test_missing_required_module_is_a_clear_error(tmp_path: Path) -> None:
    dep = "\n".join(line for line in MODULES_DEP.replace("\\\n", " ").splitlines()
                    if "vcan" not in line) + "\n"
    kernel = _fake_kernel(tmp_path, dep=dep)
    with pytest.raises(vm.VmError, match=r"no module 'vcan'"):
        vm.resolve_modules(kernel)


def test_initramfs_holds_decompressed_modules_and_is_cached(tmp_path: Path) -> None:
    busybox = next((Path(p) for p in vm.BUSYBOX_CANDIDATES if Path(p).is_file()), None)
    if busybox is None or shutil.which("cpio") is None:
        pytest.skip("busybox-static and cpio are needed to build the initramfs")
    kernel = _fake_kernel(tmp_path / "k")
    modules = vm.resolve_modules(kernel)
    cache = tmp_path / "cache"
    initrd = vm.build_initramfs(kernel, modules, busybox, cache_dir=cache)
    files = _newc_files(initrd.read_bytes())
    order = files["modules.order"].decode().split()
    assert len(order) == len(modules)
    for rel, name in zip(modules, order, strict=True):
        assert name.endswith(".ko") and not name.endswith((".xz", ".gz", ".zst"))
        assert files[f"lib/modules/{name}"] == f"ELF module {rel}".encode()
    assert files["init"].startswith(b"#!/bin/busybox sh")
    assert files["bin/busybox"] == busybox.read_bytes()
    assert files["bin/sh"] == b"busybox"  # applets are symlinks
    # cached: the same file again; a changed kernel gives a new one and drops the old
    mtime = initrd.stat().st_mtime_ns
    assert vm.build_initramfs(kernel, modules, busybox, cache_dir=cache) == initrd
    assert initrd.stat().st_mtime_ns == mtime
    os.utime(kernel.image, ns=(1, 1))
    rebuilt = vm.build_initramfs(kernel, modules, busybox, cache_dir=cache)
    assert rebuilt != initrd and rebuilt.is_file() and not initrd.exists()


def test_missing_qemu_is_a_clear_error() -> None:
    proc = subprocess.run([sys.executable, str(TOOL), "true"], capture_output=True, text=True,
                          env={**os.environ, "PATH": "/nonexistent"}, check=False, timeout=60)
    assert proc.returncode == vm.EXIT_HARNESS
    assert "qemu-system-x86_64 not found (apt-get install qemu-system-x86)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_command_script_quotes_arguments() -> None:
    script = vm._command_script(["printf", "%s\n", "a b", "$HOME", "it's"], "/work/x y",
                                {"A": "1 2"})
    proc = subprocess.run(["sh", "-n", "-c", script], capture_output=True, check=False)
    assert proc.returncode == 0
    assert "export A='1 2'" in script and "cd '/work/x y'" in script
    assert "'$HOME'" in script and "'a b'" in script
