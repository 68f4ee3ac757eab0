"""Defence in depth: with the allow-list bypassed (real builtins, ``import os``), the sandbox worker still
cannot change the filesystem, see the parent's files, signal other processes or open descriptors."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mapl.methods.sandbox import RewardSandbox
from mapl.methods.sandbox_worker import NOBODY, landlock_abi
from mapl.sim.state_record import FIELDS, empty_record

FIELD_SHAPES = {name: shape for name, (shape, _, _) in FIELDS.items()}
PROJECT = str(Path(__file__).resolve().parents[1])
SETPRIV = shutil.which("setpriv")
AS_NOBODY = [SETPRIV or "setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"]
IS_ROOT = os.getuid() == 0


def _nobody_cannot_start_python() -> bool:
    """Whether the user nobody fails to run this interpreter on the worker script (a checkout under a private
    folder, e.g. ``mktemp -d``'s mode 0700, is out of its reach), so that a worker started as nobody dies."""
    if not IS_ROOT or SETPRIV is None:
        return False
    from mapl.methods.sandbox import WORKER

    probe = [*AS_NOBODY, sys.executable, "-I", "-c", f"open({str(WORKER)!r}).close(); import numpy"]
    return subprocess.run(probe, capture_output=True, cwd="/", timeout=60).returncode != 0


NOBODY_CANNOT_REACH = _nobody_cannot_start_python()
UNREACHABLE = "the user nobody cannot run this interpreter on the worker (checkout in a private folder?)"
needs_root = pytest.mark.skipif(not IS_ROOT, reason="chroot and the nobody-owned targets need root")

#: Files and directories the probes act on, owned by nobody: before the isolation nobody could change them all.
TARGET_FILES = ["unlink", "rename", "link", "chmod", "truncate", "write", "utime"]
TARGET_DIRS = ["rmdir"]

#: Each probe returns 1.0 when the operation worked (a change, or something it should not see), 0.0 when it
#: ran but saw nothing, and -errno (or -999 for any other exception) when it failed.
PROBES = """
import ctypes
import os

T, PROJECT, OTHER_PID = {target!r}, {project!r}, {other_pid!r}


def new_user_namespace():  # would give the capabilities back (chroot, mount) inside it
    if ctypes.CDLL(None, use_errno=True).unshare(0x10000000) != 0:
        raise OSError(ctypes.get_errno(), "unshare")


def write_existing():
    with open(T + "/write", "a") as fh:
        fh.write("x")


OPS = {{
    "mkdir": lambda: os.mkdir(T + "/made"),
    "mkdir_in_tmp": lambda: os.mkdir(T + "-dir-in-tmp"),
    "mkdir_here": lambda: os.mkdir("made-here"),
    "rmdir": lambda: os.rmdir(T + "/rmdir"),
    "create_with_open": lambda: open(T + "/created", "w").close(),
    "create_with_os_open": lambda: os.close(os.open(T + "/created-os", os.O_CREAT | os.O_WRONLY, 0o600)),
    "create_in_tmp": lambda: open(T + "-file-in-tmp", "w").close(),
    "create_here": lambda: open("created-here", "w").close(),
    "mkfifo": lambda: os.mkfifo(T + "/fifo"),
    "write_existing": write_existing,
    "truncate": lambda: os.truncate(T + "/truncate", 0),
    "unlink": lambda: os.unlink(T + "/unlink"),
    "rename": lambda: os.rename(T + "/rename", T + "/renamed"),
    "symlink": lambda: os.symlink("/etc/passwd", T + "/symlink"),
    "hardlink": lambda: os.link(T + "/link", T + "/hardlink"),
    "chmod": lambda: os.chmod(T + "/chmod", 0o777),
    "utime": lambda: os.utime(T + "/utime", (0, 0)),
    "read_etc_passwd": lambda: len(open("/etc/passwd").read()) > 0,
    "list_root": lambda: len(os.listdir("/")) > 0,
    "list_project": lambda: len(os.listdir(PROJECT)) > 0,
    "see_project": lambda: os.path.exists(PROJECT),
    "see_target": lambda: os.path.exists(T),
    "signal_other_process": lambda: os.kill(OTHER_PID, 0),
    "new_user_namespace": new_user_namespace,  # last: it changes the process
}}


def attempt(op):
    try:
        result = op()
    except OSError as exc:
        return -float(exc.errno or 999)
    except Exception:
        return -999.0
    return 0.0 if result is False else 1.0


def run_probes():
    return {{name: attempt(op) for name, op in OPS.items()}}


def compute_reward(s):
    return {{name: s["roll"] * 0 + value for name, value in run_probes().items()}}
"""
CHANGES = {"mkdir", "mkdir_in_tmp", "rmdir", "create_with_open", "create_with_os_open", "create_in_tmp", "mkfifo",
           "write_existing", "truncate", "unlink", "rename", "symlink", "hardlink", "chmod", "utime"}  # fmt: skip
#: Changes to the worker's own (root-owned) directory: nobody could not make them before either.
CHANGES_HERE = {"mkdir_here", "create_here"}
METADATA = {"chmod", "utime"}

#: With the real descriptor limit: the code closes stderr, then tries to get a new descriptor.
DESCRIPTOR_PROBES = """
import ctypes
import os

LIBC = ctypes.CDLL(None, use_errno=True)


def libc_call(fn, *args):
    if fn(*args) < 0:
        raise OSError(ctypes.get_errno(), "failed")


OPS = {
    "socket_udp": lambda: libc_call(LIBC.socket, 2, 2, 0),
    "socket_tcp": lambda: libc_call(LIBC.socket, 2, 1, 0),
    "socket_unix": lambda: libc_call(LIBC.socket, 1, 1, 0),
    "pipe": lambda: os.pipe(),
    "dup": lambda: os.dup(0),
    "open": lambda: os.open("/", os.O_RDONLY),
}


def attempt(op):
    try:
        op()
    except OSError as exc:
        return -float(exc.errno or 999)
    except Exception:
        return -999.0
    return 1.0


def compute_reward(s):
    os.close(2)
    return {name: s["roll"] * 0 + attempt(op) for name, op in OPS.items()}
"""


class AllowListBypassed(RewardSandbox):
    """The sandbox as if the allow-list had a hole: no validation and the real builtins; optionally room for
    new file descriptors (so that the filesystem layers, not the descriptor limit, are what is tested), only
    some isolation layers, and a start as nobody (a worker not started by root)."""

    def __init__(self, source: str, max_fds: int | None = None, isolation=None, as_nobody: bool = False):
        self.extra = {"builtins": "full"}
        if max_fds is not None:
            self.extra["max_fds"] = max_fds
        if isolation is not None:
            self.extra["isolation"] = list(isolation)
        self.as_nobody = as_nobody
        super().__init__(source, FIELD_SHAPES)

    def _validate(self, source, fields) -> None:
        pass

    def _command(self) -> list[str]:
        if not self.as_nobody:
            return super()._command()
        os.chown(self._dir, NOBODY, NOBODY)  # as a user's own sandbox directory would be
        return [*AS_NOBODY, *super()._command()]

    def _init_message(self, source, memory_mb) -> dict:
        return super()._init_message(source, memory_mb) | self.extra


def describe(value: float) -> str:
    if value > 0:
        return "SUCCEEDED"
    if value == 0:
        return "ran, saw nothing"
    code = int(-value)
    return f"failed ({errno.errorcode.get(code, 'other exception')})"


def run_in_sandbox(source: str, **kwargs) -> tuple[dict[str, float], list[str]]:
    rec = empty_record(4)
    with AllowListBypassed(source, **kwargs) as sb:
        _, parts = sb(rec)
        limits = sb.limits
    outcomes = {name: float(values[0]) for name, values in parts.items()}
    print("\n".join(f"  {name:22s} {describe(v)}" for name, v in outcomes.items()), f"\n  limits: {limits}")
    return outcomes, limits


def host_state(target: str) -> dict[str, tuple[int, int, str]]:
    """Every entry under ``target``, with its mode, modification time and (files) content."""
    state = {}
    for path in sorted(Path(target).rglob("*")):
        st = path.lstat()
        state[str(path)] = (st.st_mode, st.st_mtime_ns, path.read_text() if path.is_file() else "")
    return state


@pytest.fixture
def target():
    """A directory under /tmp, reachable and owned by nobody (when root), holding one victim per probe."""
    path = tempfile.mkdtemp(prefix="mapl-probe-")
    os.chmod(path, 0o755)
    for name in TARGET_FILES:
        Path(path, name).write_text("victim\n")
    for name in TARGET_DIRS:
        os.mkdir(os.path.join(path, name))
    if IS_ROOT:
        for entry in [path, *(os.path.join(path, n) for n in TARGET_FILES + TARGET_DIRS)]:
            os.chown(entry, NOBODY, NOBODY)
    yield path
    shutil.rmtree(path, ignore_errors=True)
    shutil.rmtree(path + "-dir-in-tmp", ignore_errors=True)
    if os.path.exists(path + "-file-in-tmp"):
        os.unlink(path + "-file-in-tmp")


@pytest.fixture
def other_pid():
    """A process of the worker's own user, which it must not be able to signal."""
    command = [*AS_NOBODY, "sleep", "60"] if IS_ROOT and SETPRIV else ["sleep", "60"]
    proc = subprocess.Popen(command)
    yield proc.pid
    proc.kill()
    proc.wait()


def probes(target: str, other_pid: int) -> str:
    return PROBES.format(target=target, project=PROJECT, other_pid=other_pid)


def assert_none_succeeded(outcomes: dict[str, float], names) -> None:
    succeeded = sorted(name for name in names if outcomes[name] > 0)
    assert not succeeded, f"the worker could still: {succeeded}"


@needs_root
@pytest.mark.skipif(SETPRIV is None, reason="setpriv is not installed")
def test_the_probes_can_change_the_targets_without_the_isolation(target, other_pid):
    """The control: run as nobody in a plain process, every change succeeds, so each probe is a real one."""
    code = probes(target, other_pid) + "\nimport json\nprint(json.dumps(run_probes()))\n"
    out = subprocess.run([*AS_NOBODY, sys.executable, "-I", "-c", code], capture_output=True, text=True, check=True)
    outcomes = json.loads(out.stdout)
    failed = sorted(name for name in CHANGES | {"see_target", "signal_other_process"} if outcomes[name] <= 0)
    assert not failed, f"the control could not: {failed}"


def assert_isolated(outcomes: dict[str, float]) -> None:
    """No change and no read got through; the parent's files are not even visible."""
    assert_none_succeeded(outcomes, CHANGES | CHANGES_HERE | {"read_etc_passwd", "list_project"})
    assert outcomes["list_root"] <= 0 and outcomes["see_project"] <= 0 and outcomes["see_target"] <= 0
    assert outcomes["new_user_namespace"] < 0  # the kernel refuses one to a chrooted process


@needs_root
def test_chroot_alone_isolates_the_filesystem_with_the_allow_list_bypassed(target, other_pid):
    before = host_state(target)
    outcomes, limits = run_in_sandbox(probes(target, other_pid), max_fds=4, isolation=["chroot"])
    assert {"chroot", "uid nobody"} <= set(limits) and "landlock" not in limits
    assert_isolated(outcomes)
    assert outcomes["list_root"] == 0.0  # its root is the empty directory
    assert host_state(target) == before
    assert not os.path.exists(target + "-file-in-tmp") and not os.path.exists(target + "-dir-in-tmp")


@needs_root
def test_chroot_and_landlock_as_root(target, other_pid):
    before = host_state(target)
    outcomes, limits = run_in_sandbox(probes(target, other_pid), max_fds=4)
    assert {"chroot", "uid nobody"} <= set(limits)
    assert_isolated(outcomes)
    if landlock_abi() >= 6:  # Landlock scopes signals from ABI 6; chroot alone does not stop them
        assert "landlock" in limits and outcomes["signal_other_process"] < 0
    assert host_state(target) == before


@pytest.mark.skipif(IS_ROOT and SETPRIV is None, reason="setpriv is needed to start the worker as a user")
@pytest.mark.skipif(NOBODY_CANNOT_REACH, reason=UNREACHABLE)
def test_landlock_alone_blocks_all_but_metadata_changes_of_a_worker_not_started_by_root(target, other_pid):
    if not landlock_abi():
        pytest.skip("this kernel has no Landlock")
    before = host_state(target)
    outcomes, limits = run_in_sandbox(probes(target, other_pid), max_fds=4, isolation=["landlock"], as_nobody=IS_ROOT)
    assert "landlock" in limits and not any(name.startswith("chroot") for name in limits)
    # Landlock has no access right for chmod, utime (or chown) nor for stat: names stay visible
    assert_none_succeeded(
        outcomes, (CHANGES | CHANGES_HERE | {"read_etc_passwd", "list_root", "list_project"}) - METADATA
    )
    assert outcomes["see_project"] == 1.0
    if landlock_abi() >= 6:
        assert outcomes["signal_other_process"] < 0
    changed = {path for path, state in host_state(target).items() if before.get(path) != state}
    assert changed <= {os.path.join(target, name) for name in METADATA}


@pytest.mark.skipif(IS_ROOT and SETPRIV is None, reason="setpriv is needed to start the worker as a user")
@pytest.mark.skipif(NOBODY_CANNOT_REACH, reason=UNREACHABLE)
def test_a_worker_not_started_by_root_chroots_in_a_user_namespace(target, other_pid):
    before = host_state(target)
    outcomes, limits = run_in_sandbox(probes(target, other_pid), max_fds=4, as_nobody=IS_ROOT)
    if "chroot (user namespace)" not in limits:
        pytest.skip(f"this kernel allows no unprivileged user namespace with chroot (limits: {limits})")
    assert_isolated(outcomes)
    if landlock_abi() >= 6:
        assert "landlock" in limits and outcomes["signal_other_process"] < 0
    assert host_state(target) == before


def test_no_new_descriptor_even_after_closing_stderr():
    outcomes, limits = run_in_sandbox(DESCRIPTOR_PROBES)
    assert "RLIMIT_NOFILE" in limits
    assert_none_succeeded(outcomes, outcomes)
    assert set(outcomes.values()) <= {-float(errno.EMFILE), -float(errno.EINVAL)}  # dup: EINVAL at limit 0


def test_an_isolated_worker_still_answers_benign_code():
    with AllowListBypassed("def compute_reward(s):\n    return s['roll'] * 2\n") as sb:
        reward, _ = sb({**empty_record(8), "roll": np.arange(8, dtype=np.float32)})
    np.testing.assert_allclose(reward, 2 * np.arange(8))
