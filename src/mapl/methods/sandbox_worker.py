"""The sandbox's worker process: runs validated reward code on state batches sent over its stdin.

Started by ``sandbox.RewardSandbox`` as ``python -I sandbox_worker.py`` with an empty environment (no API keys)
in an empty temporary directory. It imports nothing but numpy and the standard library (not even mapl), then,
before it reads any code: isolates the filesystem (``chroot`` into that empty directory, as root or else in a
user namespace of its own where the kernel allows one; then, where the kernel has it, a Landlock ruleset that
grants no filesystem access at all), drops root to ``nobody``, and sets resource limits (address space, CPU
time, no file writes, no new file descriptors, no new processes, no core dumps). The code runs with a
restricted ``__builtins__`` and a namespace holding only allow-listed numpy functions. The layers that took
effect are reported in the ``limits`` list.

Protocol (all frames: 4-byte little-endian length, then the payload):
  parent -> worker, once: JSON {code, fields: [[name, shape]], numpy: [...], linalg: [...], memory_mb, cpu_s}
    (tests only, to simulate an allow-list bypass: "builtins": "full" runs the code with the real builtins,
    "max_fds": n leaves room for new file descriptors, "isolation": a subset of ["chroot", "landlock"] tries
    only those layers; the parent never sets these from reward code)
  worker -> parent, once: JSON {ok: true, limits: [...]} or {ok: false, error: "..."}
  then per call: parent sends 4-byte row count N + float32 (N, D) rows; the worker answers b"\\x00" + 4-byte
  header length + JSON {names} + float64 (1 + K, N) (total, then the K components), or b"\\x01" + an error text.
"""

import builtins as full_builtins
import ctypes
import json
import os
import resource
import struct
import sys
import types

import numpy as np
import numpy.linalg  # noqa: F401  (imported before the file-descriptor limit)

NOBODY = 65534
PR_SET_NO_NEW_PRIVS = 38
SYS_LANDLOCK_CREATE_RULESET, SYS_LANDLOCK_RESTRICT_SELF = 444, 446  # the same number on every architecture
LANDLOCK_CREATE_RULESET_VERSION = 1
CLONE_NEWUSER = 0x10000000
LINUX_CAPABILITY_VERSION_3 = 0x20080522


class LandlockRulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64), ("handled_access_net", ctypes.c_uint64),
                ("scoped", ctypes.c_uint64)]  # fmt: skip


class CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


def read_exact(stream, n):
    data = b""
    while len(data) < n:
        chunk = stream.read(n - len(data))
        if not chunk:
            raise EOFError
        data += chunk
    return data


def read_frame(stream):
    (n,) = struct.unpack("<I", read_exact(stream, 4))
    return read_exact(stream, n)


def write_frame(stream, payload):
    stream.write(struct.pack("<I", len(payload)) + payload)
    stream.flush()


def lock_down(memory_mb, cpu_s, max_fds=0, isolation=("chroot", "landlock")):
    """Isolate the filesystem, drop privileges and set limits; returns the names of those that took effect."""
    address_space = _address_space_bytes()  # /proc is out of reach once the filesystem is isolated
    is_root = hasattr(os, "getuid") and os.getuid() == 0
    applied = isolate_filesystem(_libc(), is_root, isolation)
    if is_root and drop_to_nobody():
        applied.append("uid nobody")
    limits = [
        ("RLIMIT_CORE", 0),
        ("RLIMIT_FSIZE", 0),
        ("RLIMIT_NPROC", 0),
        ("RLIMIT_NOFILE", int(max_fds)),  # 0, not 3: closing stdin, stdout or stderr frees no slot
        ("RLIMIT_CPU", int(cpu_s)),
    ]
    if memory_mb:
        limits.append(("RLIMIT_AS", address_space + int(memory_mb) * 2**20))
    applied += set_limits(limits)
    sys.setrecursionlimit(200)
    return applied


def isolate_filesystem(libc, is_root, layers):
    """The empty working directory as the root (as root, or in a user namespace of its own), then Landlock."""
    applied = []
    if "chroot" in layers and is_root and chroot_here():
        applied.append("chroot")
    elif "chroot" in layers and not is_root and chroot_in_user_namespace(libc):
        applied.append("chroot (user namespace)")
    if "landlock" in layers and landlock_deny_all(libc):
        applied.append("landlock")
    return applied


def drop_to_nobody():
    try:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)
    except OSError:
        return False
    return True


def set_limits(limits):
    applied = []
    for name, value in limits:
        what = getattr(resource, name, None)
        if what is None:
            continue
        try:
            resource.setrlimit(what, (value, value))
            applied.append(name)
        except (ValueError, OSError):
            pass
    return applied


def chroot_here():
    """Make the working directory the filesystem root, if it is empty, ours, and writable by us alone."""
    return _private_empty_cwd() and _chroot_cwd()


def chroot_in_user_namespace(libc):
    """Not root: a user namespace of its own lets the worker chroot (where the kernel allows unprivileged user
    namespaces); the namespace's capabilities are dropped right after."""
    if libc is None or not _private_empty_cwd() or libc.unshare(CLONE_NEWUSER) != 0:
        return False
    if not _chroot_cwd():
        return False
    header, data = CapHeader(LINUX_CAPABILITY_VERSION_3, 0), (ctypes.c_uint32 * 6)()
    return libc.capset(ctypes.byref(header), data) == 0


def _private_empty_cwd():
    try:
        info = os.stat(".")
        return info.st_uid == os.getuid() and not info.st_mode & 0o022 and not os.listdir(".")
    except OSError:
        return False


def _chroot_cwd():
    try:
        os.chroot(".")
        os.chdir("/")
    except OSError:
        return False
    return True


def landlock_deny_all(libc):
    """Restrict this process with a Landlock ruleset that handles every access right the kernel knows and
    grants none: no file or directory may be read, written, made, removed, linked or executed by path (on
    newer kernels also no TCP bind or connect, no abstract unix sockets or signals outside the sandbox).
    False where the kernel has no Landlock."""
    abi = landlock_abi(libc)
    if not abi:
        return False
    attr = LandlockRulesetAttr(*landlock_rights(abi))
    # restrict_self needs no_new_privs unless root; it also keeps exec from gaining privileges
    if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        return False
    fd = libc.syscall(SYS_LANDLOCK_CREATE_RULESET, ctypes.addressof(attr), ctypes.sizeof(attr), 0)
    if fd < 0:
        return False
    try:
        return libc.syscall(SYS_LANDLOCK_RESTRICT_SELF, fd, 0, 0) == 0
    finally:
        os.close(fd)


def landlock_abi(libc=None):
    """The kernel's Landlock ABI version; 0 where it has none."""
    libc = libc or _libc()
    if libc is None:
        return 0
    return max(0, libc.syscall(SYS_LANDLOCK_CREATE_RULESET, 0, 0, LANDLOCK_CREATE_RULESET_VERSION))


def _libc():
    """The C library with ``syscall`` and ``prctl`` typed for whole-register arguments; None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.syscall.restype, libc.syscall.argtypes = ctypes.c_long, [ctypes.c_long] * 4
        libc.prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
    except (OSError, AttributeError):
        return None
    return libc


def landlock_rights(abi):
    """(filesystem, network, scope) rights of Landlock ABI ``abi``; the kernel refuses bits it does not know."""
    fs = (1 << 13) - 1  # ABI 1: execute, write/read file, read dir, remove dir/file, make char/dir/reg/sock/...
    if abi >= 2:
        fs |= 1 << 13  # refer: link or rename into another directory
    if abi >= 3:
        fs |= 1 << 14  # truncate
    if abi >= 5:
        fs |= 1 << 15  # ioctl on devices
    net = 0b11 if abi >= 4 else 0  # bind and connect TCP
    scoped = 0b11 if abi >= 6 else 0  # abstract unix sockets, signals
    return fs, net, scoped


def _address_space_bytes():
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 2**31


def build_namespace(numpy_names, linalg_names):
    proxy = types.SimpleNamespace(**{name: getattr(np, name) for name in numpy_names if name != "linalg"})
    proxy.linalg = types.SimpleNamespace(**{name: getattr(np.linalg, name) for name in linalg_names})
    builtins = {"abs": abs, "min": min, "max": max, "float": float, "int": int, "bool": bool, "len": len,
                "round": round, "__import__": numpy_only_import}  # fmt: skip
    return {"__builtins__": builtins, "np": proxy}


def numpy_only_import(name, globals=None, locals=None, fromlist=(), level=0):
    """numpy's C code imports its own submodules through the caller's builtins (e.g. for ``astype("f4")``);
    the reward code itself cannot name ``__import__``. Only numpy modules already loaded are handed out."""
    if level == 0 and (name == "numpy" or name.startswith("numpy.")) and name in sys.modules:
        return sys.modules[name if fromlist else name.partition(".")[0]]
    raise ImportError(f"import of {name!r} is not allowed in reward code")


def as_rows(value, n, what):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (n,):
        return arr
    if arr.shape == ():
        raise ValueError(f"{what} is a single number; it must have one value per env, shape ({n},)")
    raise ValueError(f"{what} has shape {arr.shape}; it must have shape ({n},), one value per env")


def evaluate(fn, fields, rows):
    n = rows.shape[0]
    state, col = {}, 0
    for name, shape in fields:
        width = int(np.prod(shape)) if shape else 1
        block = rows[:, col : col + width]
        state[name] = block.reshape((n, *shape)) if shape else block[:, 0]
        col += width
    out = fn(state)
    if isinstance(out, dict):
        if not out or len(out) > 32:
            raise ValueError("a returned dict must hold 1 to 32 reward components")
        names = []
        for key in out:
            if not isinstance(key, str) or not key.isidentifier() or len(key) > 40:
                raise ValueError(f"component names must be identifiers of at most 40 characters, got {key!r}")
            names.append(key)
        parts = [as_rows(out[k], n, f"component {k!r}") for k in names]
        return names, np.stack([np.sum(parts, axis=0), *parts])
    return [], as_rows(out, n, "the returned reward")[None, :]


def main():
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    init = json.loads(read_frame(stdin))
    isolation = init.get("isolation", ("chroot", "landlock"))
    applied = lock_down(init.get("memory_mb"), init.get("cpu_s", 86400), init.get("max_fds", 0), isolation)
    fields = [(name, tuple(shape)) for name, shape in init["fields"]]
    namespace = build_namespace(init["numpy"], init["linalg"])
    if init.get("builtins") == "full":  # tests only: what the other layers hold when the allow-list is bypassed
        namespace["__builtins__"] = full_builtins
    try:
        exec(compile(init["code"], "<reward code>", "exec"), namespace)  # validated by the parent first
        fn = namespace["compute_reward"]
    except Exception as exc:  # the code's own failure, reported to its author
        write_frame(stdout, json.dumps({"ok": False, "error": f"{type(exc).__name__}: {exc}"[:1000]}).encode())
        return
    write_frame(stdout, json.dumps({"ok": True, "limits": applied}).encode())
    width = sum(int(np.prod(s)) if s else 1 for _, s in fields)
    while True:
        try:
            payload = read_frame(stdin)
        except EOFError:
            return
        (n,) = struct.unpack("<I", payload[:4])
        rows = np.frombuffer(payload[4:], dtype=np.float32).reshape(n, width)
        try:
            names, values = evaluate(fn, fields, rows)
        except BaseException as exc:  # noqa: BLE001  (any failure of untrusted code goes back as text)
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            write_frame(stdout, b"\x01" + f"{type(exc).__name__}: {exc}"[:1000].encode("utf-8", "replace"))
            continue
        header = json.dumps({"names": names}).encode()
        write_frame(stdout, b"\x00" + struct.pack("<I", len(header)) + header + values.astype("<f8").tobytes())


if __name__ == "__main__":
    main()
