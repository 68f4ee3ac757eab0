"""A loopback OpenAI-compatible chat-completions server that answers from the rule teacher.

For tests, benchmarks and dry runs of the LLM path without a model: it reads the pairs back from the prompt's
JSON data block, answers them with a :class:`RuleTeacher` (truthful by default) and can be told to misbehave,
one scripted behaviour per request, to exercise the client's retries and the parser:

``ok``, ``slow:SECONDS``, ``429:RETRY_AFTER``, ``500``, ``503``, ``401``, ``drop`` (close the connection
without a response), ``fence``, ``prose``, ``trailing_comma``, ``truncate``, ``short``, ``bad_value``,
``garbage``, ``empty``.

``code_reply`` is the answer to requests without a pairs data block (the LLM Reward method's request for
reward code). ``say(text, ...)`` queues literal reply texts (for example reward code for the LLM Reward method): each of
the next requests is answered with the next one, and the last one is repeated once the queue is empty.

To stand in for a small local server: ``refuse=("json_schema",)`` answers a request with that ``response_format``
type with HTTP 500 (as llama-cpp-python's server does), and ``context_tokens=N`` refuses a prompt of more than N
tokens (4 characters each) with llama-cpp-python's 400. ``received`` holds every request body, in order.
"""

from __future__ import annotations

import functools
import hashlib
import json
import socket
import threading
import time
from collections import Counter, deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from mapl.objectives.prompts import PairBatch, Query, extract_data
from mapl.objectives.spec import load_objectives
from mapl.teachers.rule_teacher import RuleTeacher

OK_BEHAVIOURS = ("ok", "fence", "prose", "trailing_comma", "truncate", "short", "bad_value", "garbage", "empty")


@functools.lru_cache(maxsize=32)
def _objectives(names: tuple[str, ...]):
    return tuple(load_objectives(list(names)))


def _batch_from_data(data: dict) -> tuple[Query, PairBatch, np.ndarray]:
    task = data["task"]
    objectives = _objectives(tuple(task["objectives"]))
    pairs = data["pairs"]
    sides = [
        {name: np.array([p[side][name] for p in pairs], np.float32) for name in pairs[0][side]}
        for side in ("trajectory_0", "trajectory_1")
    ]
    digests = [hashlib.sha256(json.dumps(p, sort_keys=True).encode()).digest()[:8] for p in pairs]
    keys = np.frombuffer(b"".join(digests), np.uint64)
    ids = np.arange(len(pairs))
    return Query(task["strategy"], objectives), PairBatch(ids, ids, ids, *sides, int(task["steps"])), keys


def _mangle(text: str, behaviour: str) -> str:
    if behaviour == "fence":
        return f"```json\n{text}\n```"
    if behaviour == "prose":
        return f"Here is my analysis of the pairs.\n{text}\nI hope this helps."
    if behaviour == "trailing_comma":
        return text[:-1] + ",]" if text.endswith("]") else text
    if behaviour == "truncate":
        return text[: max(1, len(text) // 2)]
    if behaviour == "short":
        values = json.loads(text)
        return json.dumps(values[:-1] if isinstance(values, list) else values)
    if behaviour == "bad_value":
        return text.replace("0", "7", 1) if "0" in text else text.replace("1", "7", 1)
    if behaviour == "garbage":
        return "I cannot compare these trajectories without more context."
    if behaviour == "empty":
        return ""
    return text


class LoopbackLLM:
    """Start with ``with LoopbackLLM() as server:``; point a client at ``server.base_url``."""

    def __init__(
        self,
        teacher: RuleTeacher | None = None,
        delay: float = 0.0,
        code_reply: str | None = None,
        port: int = 0,
        refuse: tuple[str, ...] = (),
        context_tokens: int | None = None,
    ) -> None:
        self.teacher = teacher or RuleTeacher(error_rates={"all": 0.0}, sample_flip_rate=0.0)
        self.code_reply = code_reply
        self.port = port
        self.delay = delay  # seconds before every answer
        self.refuse = tuple(refuse)  # response_format types answered with a 500
        self.context_tokens = context_tokens
        self.received: list[dict] = []
        self.counts: Counter[str] = Counter()
        self.answered: Counter[str] = Counter()  # X-Mapl-Request key -> 200 responses written
        self._script: deque[str] = deque()
        self._literal: deque[str] = deque()
        self.last_literal: str | None = None
        self.bodies: list[dict] = []  # request bodies answered with literal texts, in order
        self._lock = threading.Lock()
        self._httpd: ThreadingHTTPServer | None = None

    # --- control -----------------------------------------------------------------------------------------

    @property
    def base_url(self) -> str:
        assert self._httpd is not None, "start the server first"
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    def script(self, *behaviours: str) -> None:
        """Behaviours for the next requests, in order; afterwards requests are answered normally."""
        with self._lock:
            self._script.extend(behaviours)

    def say(self, *texts: str) -> None:
        """Literal reply texts for the next requests, in order (the last is repeated afterwards)."""
        with self._lock:
            self._literal.extend(texts)

    def _literal_reply(self, body: dict) -> str | None:
        with self._lock:
            if self._literal:
                self.last_literal = self._literal.popleft()
            if self.last_literal is not None:
                self.bodies.append(body)
            return self.last_literal

    def start(self) -> LoopbackLLM:
        handler = type("Handler", (_Handler,), {"owner": self})
        self._httpd = ThreadingHTTPServer(("127.0.0.1", self.port), handler)
        self._httpd.daemon_threads = True
        threading.Thread(target=self._httpd.serve_forever, args=(0.02,), name="loopback-llm", daemon=True).start()
        return self

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> LoopbackLLM:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _next(self) -> str:
        with self._lock:
            self.counts["requests"] += 1
            return self._script.popleft() if self._script else "ok"

    def _count(self, key: str, answered: str | None = None) -> None:
        with self._lock:
            self.counts[key] += 1
            if answered is not None:
                self.answered[answered] += 1

    # --- answers -----------------------------------------------------------------------------------------

    def answer(self, body: dict, sample: int) -> str:
        """The rule teacher's reply text for a chat-completions request body (``code_reply`` without pairs)."""
        try:
            data = extract_data(body["messages"])
        except ValueError:
            if self.code_reply is None:
                raise
            return self.code_reply
        query, batch, keys = _batch_from_data(data)
        answers = self.teacher.decide(query, batch, sample, keys=keys)
        as_lists = {k: [int(v) if v >= 0 else None for v in a] for k, a in answers.items()}
        payload = as_lists if query.strategy == "mosq" else next(iter(as_lists.values()))
        return json.dumps(payload)


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    owner: LoopbackLLM

    def log_message(self, format, *args) -> None:  # quiet
        return

    def _send(self, status: int, payload: dict, headers: dict[str, str] | None = None) -> bool:
        data = json.dumps(payload).encode()
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)
            self.wfile.flush()
            return True
        except OSError:  # the client gave up (timeout) and closed the socket
            return False

    def _error(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        self._send(status, {"error": {"message": message, "type": "loopback", "code": status}}, headers)

    def _refused(self, body: dict) -> bool:
        """Answer as a small local server does: 500 for a refused response_format, 400 for a long prompt."""
        server = self.owner
        kind = (body.get("response_format") or {}).get("type")
        if kind in server.refuse:
            server._count(f"refused_{kind}")
            self._error(500, f"loopback refuses response_format {kind}")
            return True
        tokens = sum(len(m.get("content") or "") for m in body.get("messages", [])) // 4
        if server.context_tokens is not None and tokens > server.context_tokens:
            server._count("context_length")
            message = (
                f"This model's maximum context length is {server.context_tokens} tokens. However, you requested "
                f"{tokens} tokens ({tokens} in the messages, None in the completion). Please reduce the length of "
                "the messages or completion."
            )
            self._error(400, message)
            return True
        return False

    def do_POST(self) -> None:
        server = self.owner
        body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))) or b"{}")
        if not self.path.rstrip("/").endswith("/chat/completions"):
            self._error(404, f"no route {self.path}")
            return
        with server._lock:
            server.received.append(body)
        if self._refused(body):
            return
        behaviour = server._next()
        name, _, arg = behaviour.partition(":")
        key = self.headers.get("X-Mapl-Request", "")
        sample = int(key.rpartition(":")[2]) if key.rpartition(":")[2].isdigit() else 0
        if name == "drop":
            server._count("dropped")
            self.close_connection = True
            self.connection.shutdown(socket.SHUT_RDWR)
            return
        if name in ("429", "500", "503", "401"):
            server._count(f"status_{name}")
            headers = {"Retry-After": arg} if arg else None
            self._error(int(name), f"loopback says {name}", headers)
            return
        time.sleep(float(arg) if name == "slow" else server.delay)
        text = server._literal_reply(body)
        if text is None:
            try:
                text = server.answer(body, sample)
            except (ValueError, KeyError, StopIteration) as exc:
                self._error(400, f"loopback cannot answer this request: {exc}")
                return
        text = _mangle(text, name if name in OK_BEHAVIOURS else "ok")
        prompt_chars = sum(len(m.get("content") or "") for m in body.get("messages", []))
        payload = {
            "id": f"chatcmpl-loopback-{server.counts['requests']}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": body.get("model", "loopback"),
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
            "usage": {
                "prompt_tokens": prompt_chars // 4,
                "completion_tokens": max(1, len(text) // 4),
                "total_tokens": prompt_chars // 4 + max(1, len(text) // 4),
            },
        }
        if self._send(200, payload):  # a slow reply may have come after the client gave up: not "answered"
            server._count("answered_slow" if name == "slow" else "answered", None if name == "slow" else key)
