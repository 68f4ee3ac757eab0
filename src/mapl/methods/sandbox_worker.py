"""The sandbox's worker process: runs validated reward code on state batches sent over its stdin.

Started by ``sandbox.RewardSandbox`` as ``python -I sandbox_worker.py`` with an empty environment (no API keys)
in an empty temporary directory. It imports nothing but numpy and the standard library (not even mapl), then,
before it reads any code: drops root to ``nobody``, and sets resource limits (address space, CPU time, no
file writes, no new file descriptors, no new processes, no core dumps). The code runs with a restricted
``__builtins__`` and a namespace holding only allow-listed numpy functions.

Protocol (all frames: 4-byte little-endian length, then the payload):
  parent -> worker, once: JSON {code, fields: [[name, shape]], numpy: [...], linalg: [...], memory_mb, cpu_s}
  worker -> parent, once: JSON {ok: true, limits: [...]} or {ok: false, error: "..."}
  then per call: parent sends 4-byte row count N + float32 (N, D) rows; the worker answers b"\\x00" + 4-byte
  header length + JSON {names} + float64 (1 + K, N) (total, then the K components), or b"\\x01" + an error text.
"""

import json
import os
import resource
import struct
import sys
import types

import numpy as np
import numpy.linalg  # noqa: F401  (imported before the file-descriptor limit)

NOBODY = 65534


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


def lock_down(memory_mb, cpu_s):
    """Drop privileges and set limits; returns the names of the limits that took effect."""
    applied = []
    if hasattr(os, "getuid") and os.getuid() == 0:
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            applied.append("uid nobody")
        except OSError:
            pass
    limits = [
        ("RLIMIT_CORE", 0),
        ("RLIMIT_FSIZE", 0),
        ("RLIMIT_NPROC", 0),
        ("RLIMIT_NOFILE", 3),
        ("RLIMIT_CPU", int(cpu_s)),
    ]
    if memory_mb:
        current = _address_space_bytes()
        limits.append(("RLIMIT_AS", current + int(memory_mb) * 2**20))
    for name, value in limits:
        what = getattr(resource, name, None)
        if what is None:
            continue
        try:
            resource.setrlimit(what, (value, value))
            applied.append(name)
        except (ValueError, OSError):
            pass
    sys.setrecursionlimit(200)
    return applied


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
    applied = lock_down(init.get("memory_mb"), init.get("cpu_s", 86400))
    fields = [(name, tuple(shape)) for name, shape in init["fields"]]
    namespace = build_namespace(init["numpy"], init["linalg"])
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
