"""Run untrusted reward code in a separate, locked-down process, one batched call per env step.

Two walls: ``reward_code.validate`` refuses anything outside a small loop-free numpy subset before the code
leaves this process; the worker (``sandbox_worker.py``) then runs it with an empty environment, with an empty
directory as its filesystem root (``chroot``) and as ``nobody`` when started by root, under a Landlock ruleset
that allows no filesystem access where the kernel has Landlock, under resource limits, with restricted
builtins and only the allow-listed numpy functions (``limits`` names the layers that took effect). Every call
has a wall-clock limit; a worker that overruns, dies or answers malformed bytes is killed and reported.
Results come back as raw float64 bytes (never pickles) and are checked for shape here.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mapl.methods.reward_code import LINALG_FUNCTIONS, NUMPY_FUNCTIONS, RewardCodeError, validate

WORKER = Path(__file__).with_name("sandbox_worker.py")
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")


class RewardSandbox:
    """``sandbox(record) -> (reward (N,), {component: (N,)})`` for a state record of N envs."""

    def __init__(
        self,
        source: str,
        fields: dict[str, tuple[int, ...]],
        timeout_s: float = 2.0,
        memory_mb: int = 1024,
        startup_timeout_s: float = 60.0,
    ):
        self._validate(source, fields)
        self.fields = {name: tuple(shape) for name, shape in fields.items()}
        self.width = sum(int(np.prod(s)) if s else 1 for s in self.fields.values())
        self.timeout_s = float(timeout_s)
        self._dir = tempfile.mkdtemp(prefix="mapl-sandbox-")  # the worker's root when started by root
        os.chmod(self._dir, 0o755)
        env = {"PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self._proc = subprocess.Popen(
            self._command(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            cwd=self._dir,
            env=env,
            close_fds=True,
            start_new_session=True,  # not in the terminal's process group: Ctrl-C is for the run to handle
        )
        try:
            self._send(json.dumps(self._init_message(source, memory_mb)).encode(), startup_timeout_s)
            reply = json.loads(self._receive(startup_timeout_s, limit=1 << 16))
        except RewardCodeError:
            self.close()
            raise
        if not isinstance(reply, dict) or not reply.get("ok"):
            self.close()
            raise RewardCodeError(f"the code failed to load: {str(reply.get('error', reply))[:1000]}")
        self.limits = list(reply.get("limits", []))

    # --- the worker (tests override these to simulate an allow-list bypass) -------------------------------
    def _validate(self, source: str, fields: dict[str, tuple[int, ...]]) -> None:
        validate(source, fields)

    def _command(self) -> list[str]:
        return [sys.executable, "-I", str(WORKER)]

    def _init_message(self, source: str, memory_mb: int) -> dict:
        return {
            "code": source,
            "fields": [[name, list(shape)] for name, shape in self.fields.items()],
            "numpy": sorted(NUMPY_FUNCTIONS),
            "linalg": sorted(LINALG_FUNCTIONS),
            "memory_mb": int(memory_mb),
            "cpu_s": 86400,
        }

    # --- framing -----------------------------------------------------------------------------------------
    def _send(self, payload: bytes, timeout: float) -> None:
        data = memoryview(struct.pack("<I", len(payload)) + payload)
        fd = self._proc.stdin.fileno()
        deadline = time.monotonic() + timeout
        while data:
            if not select.select([], [fd], [], max(0.0, deadline - time.monotonic()))[1]:
                self._fail("the reward code timed out (the sandbox stopped reading)")
            try:
                written = os.write(fd, data[: 1 << 16])
            except (BrokenPipeError, OSError):
                self._fail("the sandbox process died")
            data = data[written:]

    def _read(self, n: int, deadline: float) -> bytes:
        fd = self._proc.stdout.fileno()
        chunks, got = [], 0
        while got < n:
            if not select.select([fd], [], [], max(0.0, deadline - time.monotonic()))[0]:
                self._fail(f"the reward code timed out (no answer within {self.timeout_s:g} s)")
            chunk = os.read(fd, min(n - got, 1 << 20))
            if not chunk:
                code = self._proc.poll()
                self._fail(f"the sandbox process died (exit status {code}): the code crashed or hit a resource limit")
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)

    def _receive(self, timeout: float, limit: int) -> bytes:
        deadline = time.monotonic() + timeout
        (n,) = struct.unpack("<I", self._read(4, deadline))
        if n > limit:
            self._fail(f"the sandbox answered {n} bytes, more than the {limit} expected")
        return self._read(n, deadline)

    def _fail(self, message: str):
        self.close()
        raise RewardCodeError(message)

    # --- calls -------------------------------------------------------------------------------------------
    def pack(self, record: dict[str, np.ndarray]) -> np.ndarray:
        """The record's fields as one float32 (N, D) block, in ``fields`` order."""
        n = len(next(iter(record.values())))
        cols = [np.asarray(record[name], dtype=np.float32).reshape(n, -1) for name in self.fields]
        return np.ascontiguousarray(np.concatenate(cols, axis=1))

    def __call__(self, record: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if self._proc is None:
            raise RewardCodeError("the sandbox is closed")
        rows = self.pack(record)
        n = rows.shape[0]
        self._send(struct.pack("<I", n) + rows.tobytes(), self.timeout_s)
        reply = self._receive(self.timeout_s, limit=(33 * n * 8) + (1 << 16))
        if reply[:1] == b"\x01":
            raise RewardCodeError(f"the reward code raised {reply[1:].decode('utf-8', 'replace')}")
        if reply[:1] != b"\x00" or len(reply) < 5:
            self._fail("the sandbox answered malformed bytes")
        (hlen,) = struct.unpack("<I", reply[1:5])
        try:
            names = json.loads(reply[5 : 5 + hlen])["names"]
        except (ValueError, KeyError, TypeError):
            self._fail("the sandbox answered a malformed header")
        if not isinstance(names, list) or not all(isinstance(k, str) and set(k) <= _NAME_CHARS for k in names):
            self._fail("the sandbox answered malformed component names")
        body = reply[5 + hlen :]
        if len(body) != (1 + len(names)) * n * 8:
            self._fail("the sandbox answered the wrong number of values")
        values = np.frombuffer(body, dtype="<f8").reshape(1 + len(names), n)
        return values[0].copy(), {k: values[i + 1].copy() for i, k in enumerate(names)}

    def close(self) -> None:
        proc, self._proc = getattr(self, "_proc", None), None
        if proc is not None:
            for pipe in (proc.stdin, proc.stdout):
                try:
                    pipe.close()
                except OSError:
                    pass
            proc.kill()
            proc.wait()
        if getattr(self, "_dir", None):
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def __enter__(self) -> RewardSandbox:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
