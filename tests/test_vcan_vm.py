"""Real SocketCAN: two processes on vcan0 through python-can's socketcan interface.

The development and CI kernels have no CAN, so tools/vcan-vm boots a stock Debian kernel
under qemu and runs the job there. These are the tests of the harness's own behaviour that
need no VM (reasons, argument quoting); they always run. The harness's test in a booted VM
(two processes exchanging frames on vcan0) is in tests/test_vcan_two_process.py, after the VM
job in the same process; tools/vcan-vm's lock keeps any two boots on the machine apart.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
VM = ROOT / "tools" / "vcan-vm"


def _tool(*args: str, env: dict[str, str] | None = None, timeout: float = 60):
    return subprocess.run(
        [sys.executable, str(VM), *args], capture_output=True, text=True, env=env, timeout=timeout
    )


def _load_vm_module() -> ModuleType:
    loader = importlib.machinery.SourceFileLoader("vcan_vm_tool", str(VM))
    spec = importlib.util.spec_from_loader("vcan_vm_tool", loader)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["vcan_vm_tool"] = mod  # dataclasses look their module up while being built
    loader.exec_module(mod)
    return mod


def test_check_names_the_missing_prerequisite(tmp_path: Path) -> None:
    # No qemu on PATH: --check must fail and say why in one line, never pass silently.
    env = dict(os.environ, PATH=str(tmp_path))
    r = _tool("--check", env=env)
    assert r.returncode == 1
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("vcan-vm: cannot boot the VM here:")
    assert "qemu-system-x86_64" in lines[0]


def test_check_rejects_a_missing_kernel() -> None:
    env = dict(os.environ, VCAN_VM_KERNEL="/nonexistent/vmlinuz-0.0.0")
    r = _tool("--check", env=env)
    assert r.returncode == 1
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vcan-vm: cannot boot the VM here:")


def test_job_script_passes_argv_env_and_cwd_verbatim(tmp_path: Path) -> None:
    # The generated job.sh is run by the guest's /bin/sh (the host's, via chroot); running it
    # here with the same shell checks the quoting without booting anything.
    mod = _load_vm_module()
    jobdir = tmp_path / "job"
    jobdir.mkdir()
    cwd = tmp_path / "a dir with 'quotes' and $x"
    cwd.mkdir()
    argv = [
        sys.executable,
        "-c",
        "import json, os, sys; print(json.dumps([sys.argv[1:], os.getcwd(), os.environ['ODD']]))",
        "a b",
        "$(touch pwned)",
        "it's",
        "*",
        "",
        "line\nbreak",
    ]
    env = {"PATH": os.environ["PATH"], "ODD": "x'y\"z $HOME `id`\n", "TMPDIR": "/host/only"}
    mod.write_job(jobdir, argv, str(cwd), env, [])
    r = subprocess.run(["/bin/sh", str(jobdir / "job.sh")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    args, seen_cwd, odd = json.loads(r.stdout)
    assert args == argv[3:]
    assert seen_cwd == str(cwd)
    assert odd == env["ODD"]
    assert not (cwd / "pwned").exists()
    assert "TMPDIR=/tmp" in (jobdir / "job.sh").read_text()  # the host's TMPDIR is not passed


def _prereqs(mod: ModuleType):  # noqa: ANN202
    try:
        return mod.find_prereqs()
    except mod.Unavailable as e:
        pytest.skip(f"vcan-vm: cannot boot the VM here: {e}")


def test_optional_modules_are_resolved_with_their_dependencies_or_say_why(tmp_path) -> None:
    """--module: vivid (the guest kernel's virtual V4L2 driver) comes with its dependencies,
    dependencies first; a module the kernel lacks is reported, not fatal."""
    import gzip

    mod = _load_vm_module()
    p = _prereqs(mod)
    vivid, missing = mod.resolve_optional(p, ["vivid n_devs=1", "no_such_module_xyz"])
    assert missing.files == () and "no_such_module_xyz" in missing.missing
    if vivid.missing:
        pytest.skip(f"this kernel has no vivid: {vivid.missing}")
    names = [f.name.split(".ko")[0].replace("-", "_") for f in vivid.files]
    assert names[-1] == "vivid" and "videodev" in names and vivid.params == "n_devs=1"
    assert names.index("mc") < names.index("videodev") < names.index("vivid")
    # Nothing the CAN set loads already is loaded twice.
    base = {m.name.split(".ko")[0].replace("-", "_") for m in p.modules}
    assert not base & set(names)
    # The initramfs carries the files and the load list the guest's /init reads.
    os.environ["XDG_CACHE_HOME"] = str(tmp_path)
    try:
        img = mod.build_initramfs(p, [vivid, missing])
    finally:
        del os.environ["XDG_CACHE_HOME"]
    blob = gzip.decompress(img.read_bytes())
    assert b"modules.optional" in blob and b"vivid vivid.ko n_devs=1" in blob
    assert b"no_such_module_xyz failed: " in blob  # modules.missing, copied to module-status
    assert f"echo {mod.GUEST_RMEM_BYTES} > /proc/sys/net/core/rmem_default".encode() in blob


def test_cli_rejects_a_missing_command() -> None:
    r = _tool()
    assert r.returncode == 2 and "no command given" in r.stderr


def test_a_second_vm_waits_for_the_first_and_says_so(tmp_path: Path, capsys) -> None:
    """tools/vcan-vm runs one VM at a time on the machine: its lock, held by another process,
    is waited for with one line naming that process, and taken once it is released."""
    import threading
    import time

    mod = _load_vm_module()
    lock = tmp_path / "vm.lock"
    released = tmp_path / "released"
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import fcntl, os, sys\n"
         f"fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT)\n"
         "fcntl.flock(fd, fcntl.LOCK_EX); os.pwrite(fd, b'%d\\n' % os.getpid(), 0)\n"
         "print('held', flush=True); sys.stdin.readline()\n"
         f"open({str(released)!r}, 'w').close()\n"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    got: list[bool] = []

    def second() -> None:
        with mod.one_vm_at_a_time(lock):
            got.append(released.exists())  # only after the holder let go

    try:
        assert holder.stdout.readline().strip() == "held"
        t = threading.Thread(target=second, daemon=True)
        t.start()
        err = ""
        deadline = time.monotonic() + 60
        while "waiting" not in err and time.monotonic() < deadline and t.is_alive():
            time.sleep(0.01)
            err += capsys.readouterr().err
        assert err == f"vcan-vm: waiting for another VM on this machine (pid {holder.pid}) to end\n"
        assert got == []  # still waiting
        holder.stdin.write("\n")  # let go
        holder.stdin.flush()
        t.join(timeout=60)
        assert got == [True]
    finally:
        holder.kill()
        holder.wait()
    assert capsys.readouterr().err.startswith("vcan-vm: waited ")
    assert lock.read_text() == f"{os.getpid()}\n"  # the lock now names this process
