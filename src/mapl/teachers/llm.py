"""The LLM teacher: chat completions from any OpenAI-compatible endpoint through the ``openai`` SDK.

The SDK's own retries are off (``max_retries=0``); this module retries 429, 408/409, 5xx, timeouts and dropped
connections itself, with exponential backoff and jitter, waiting at least what a ``Retry-After`` header asks.
A per-run budget caps HTTP requests and tokens. The API key comes from ``MAPL_LLM_API_KEY`` or
``OPENAI_API_KEY`` and lives only in the client object: it is never stored, logged or put in an error message.

Preference requests are constrained to their JSON answer where the server allows it (:mod:`mapl.teachers.structured`);
under ``structured="auto"`` a mode the server refuses (a 400, 422 or 500 whose message names the field:
llama-cpp-python answers OpenAI's ``json_schema`` with a 500) is dropped for the next one at once, not retried.
A loopback endpoint (a local server, which answers one request at a time) gets one request in flight, a long
timeout, a completion cap sized to the answer, and no cost line unless prices are given.
"""

from __future__ import annotations

import email.utils
import hashlib
import json
import logging
import os
import random
import re
import threading
import time
import urllib.parse
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

from mapl.errors import ConfigError
from mapl.objectives.prompts import Query
from mapl.teachers.structured import (
    AUTO_ORDER,
    GRAMMAR_PLACEHOLDER,
    MODES,
    SCHEMA_PLACEHOLDER,
    Answer,
    answer_for,
    expand_extra_body,
    reply_token_budget,
    request_fields,
)
from mapl.teachers.teacher import FatalTeacherError, Reply, Request, TeacherError

log = logging.getLogger("mapl.teachers")
DEFAULT_MODEL = "gpt-5-mini"
KEY_VARIABLES = ("MAPL_LLM_API_KEY", "OPENAI_API_KEY")
# USD per 1M tokens; OpenAI's list prices for gpt-5-mini when this was written, applied only to OpenAI's endpoint.
DEFAULT_PRICE_INPUT = 0.25
DEFAULT_PRICE_OUTPUT = 2.00
RETRY_STATUS = (408, 409)  # besides 429 and 5xx
REFUSAL_STATUS = (400, 422, 500, 501)  # how servers refuse a structured-output field they do not know
# words that the refusal of a mode's request field names (llama-cpp-python: "Input should be 'text' or
# 'json_object'" at ('body', 'response_format', 'type'))
REFUSAL_WORDS = {
    "json_schema": ("response_format", "json_schema", "schema"),
    "response_format": ("response_format", "json_object", "schema"),
    "grammar": ("grammar",),
}
# Always sent: servers differ when none is (llama-cpp-python 0.8); 1 is OpenAI's default and the only value its
# reasoning models (the paper's GPT-5-mini) accept.
DEFAULT_TEMPERATURE = 1.0
REMOTE_CONCURRENCY, REMOTE_TIMEOUT = 8, 120.0
LOCAL_CONCURRENCY, LOCAL_TIMEOUT = 1, 900.0  # a 6.9k-token prompt took ~170 s on one busy core
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1", "0.0.0.0")
_CONTEXT_ERROR = re.compile(r"context[ _](?:length|size|window)|maximum context|too many tokens", re.IGNORECASE)
_CONTEXT_SIZE = re.compile(r"maximum context length is (\d+)|\bn_ctx\W+(\d+)|context window of (\d+)")


@dataclass(frozen=True)
class LLMConfig:
    """Endpoint, sampling, retry, budget and price settings (no secrets: the key is read from the environment).

    ``None`` for timeout, concurrency, temperature and prices means: chosen from the endpoint (see the
    properties below).
    """

    model: str = DEFAULT_MODEL
    base_url: str | None = None  # None: the SDK's default (OpenAI), or OPENAI_BASE_URL
    timeout: float | None = None  # seconds per HTTP request
    max_retries: int = 6
    backoff_base: float = 1.0  # seconds; doubles per retry
    backoff_max: float = 60.0
    concurrency: int | None = None
    temperature: float | None = None
    max_completion_tokens: int | None = None  # None: a cap sized to the answer on loopback, none elsewhere; 0: none
    reasoning_effort: str | None = None
    max_requests: int | None = None  # per-run budget on HTTP requests (retries included)
    max_tokens: int | None = None  # per-run budget on prompt + completion tokens
    price_input: float | None = None  # USD per 1M tokens; None: gpt-5-mini's on OpenAI's endpoint, else unknown
    price_output: float | None = None
    structured: str = "auto"  # one of structured.MODES
    extra_body: dict | None = None  # sent with every request ("$schema" / "$grammar" filled in per batch)
    context_window: int | None = None  # tokens; None: learned from the server's first context-length refusal
    max_pairs: int | None = None  # most pairs per request, below the labeler's batch size (CPU servers: few)

    def __post_init__(self) -> None:
        if self.structured not in MODES:
            raise ConfigError(f"unknown structured-answer mode {self.structured!r} (choose from {', '.join(MODES)})")
        if self.extra_body is not None and not isinstance(self.extra_body, dict):
            raise ConfigError("the extra request body must be a JSON object")

    @property
    def host(self) -> str:
        return (urllib.parse.urlsplit(self.base_url).hostname or "") if self.base_url else "api.openai.com"

    @property
    def loopback(self) -> bool:
        """A server on this machine: answers one request at a time, slowly, and costs nothing per token."""
        return self.host in LOOPBACK_HOSTS or self.host.startswith("127.")

    @property
    def openai(self) -> bool:
        return self.host == "api.openai.com" or self.host.endswith(".openai.com")

    @property
    def request_timeout(self) -> float:
        if self.timeout is not None:
            return self.timeout
        return LOCAL_TIMEOUT if self.loopback else REMOTE_TIMEOUT

    @property
    def in_flight(self) -> int:
        if self.concurrency is not None:
            return self.concurrency
        return LOCAL_CONCURRENCY if self.loopback else REMOTE_CONCURRENCY

    @property
    def sampling_temperature(self) -> float:
        return DEFAULT_TEMPERATURE if self.temperature is None else self.temperature

    def prices(self) -> tuple[float, float] | None:
        """USD per 1M (prompt, completion) tokens, or None when unknown (no cost is reported then)."""
        if self.price_input is None and self.price_output is None:
            return (DEFAULT_PRICE_INPUT, DEFAULT_PRICE_OUTPUT) if self.openai else None
        return (self.price_input or 0.0, self.price_output or 0.0)

    def public(self) -> dict:
        """The settings as a dict safe to store: the base URL loses any user, password or query string."""
        out = asdict(self)
        if self.base_url:
            parts = urllib.parse.urlsplit(self.base_url)
            host = parts.hostname or ""
            netloc = f"{host}:{parts.port}" if parts.port else host
            out["base_url"] = urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, "", ""))
        return out


def resolve_api_key(base_url: str | None) -> str:
    """The key from the environment; local endpoints without one get a placeholder."""
    for name in KEY_VARIABLES:
        if os.environ.get(name):
            return os.environ[name]
    if base_url is None or "api.openai.com" in base_url:
        raise ConfigError(f"no API key for the OpenAI API: set {' or '.join(KEY_VARIABLES)}")
    return "not-needed"


def retry_after_seconds(headers) -> float | None:
    """Seconds asked by ``retry-after-ms`` / ``retry-after`` (number or HTTP date), or None."""
    if headers is None:
        return None
    for name, scale in (("retry-after-ms", 1e-3), ("retry-after", 1.0)):
        value = headers.get(name)
        if value is None:
            continue
        try:
            return max(0.0, float(value) * scale)
        except ValueError:
            try:
                return max(0.0, email.utils.parsedate_to_datetime(value).timestamp() - time.time())
            except (TypeError, ValueError):
                return None
    return None


class LLMTeacher:
    """Answers requests with chat completions; thread-safe, so the labeler may run ``concurrency`` at once."""

    name = "llm"

    def __init__(
        self,
        config: LLMConfig,
        api_key: str | None = None,
        sleep: Callable[[float], None] = time.sleep,
        seed: int | None = None,
    ) -> None:
        import openai  # the SDK is heavy; only LLM runs pay for it

        self.config = config
        self._openai = openai
        key = api_key or resolve_api_key(config.base_url)
        self._secret = key
        self._client = openai.OpenAI(
            base_url=config.base_url, api_key=key, timeout=config.request_timeout, max_retries=0
        )
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._modes = list(AUTO_ORDER) if config.structured == "auto" else [config.structured]
        self._context: int | None = config.context_window

    model = property(lambda self: self.config.model)
    temperature = property(lambda self: self.config.sampling_temperature)
    concurrency = property(lambda self: self.config.in_flight)
    context_window = property(lambda self: self._context)  # tokens, when known
    max_pairs = property(lambda self: self.config.max_pairs)

    @property
    def structured_mode(self) -> str:
        """The structured-answer mode requests use now (``none`` once ``auto`` ran out of modes)."""
        with self._lock:
            return self._modes[0] if self._modes else "none"

    def cache_model(self, query: Query) -> str:
        """Model name plus the sampling settings that change answers (not the URL: a moved server keeps its cache)."""
        c = self.config
        t = c.sampling_temperature
        extra = hashlib.sha256(json.dumps(c.extra_body, sort_keys=True).encode()).hexdigest()[:8]
        settings = {
            "temperature": None if t == DEFAULT_TEMPERATURE else t,
            "reasoning_effort": c.reasoning_effort,
            "max_completion_tokens": c.max_completion_tokens,
            "structured": None if c.structured == "auto" else c.structured,  # the default keeps the bare name
            "extra_body": extra if c.extra_body else None,
        }
        return " ".join([c.model, *(f"{k}={v}" for k, v in settings.items() if v is not None)])

    def check(self, queries: Sequence[Query]) -> None:
        return None

    def settings(self) -> dict:
        return {"teacher": self.name, **self.config.public()}

    # --- accounting --------------------------------------------------------------------------------------

    def _take_budget(self) -> None:
        c = self.config
        with self._lock:
            if c.max_requests is not None and self._counts["http_requests"] >= c.max_requests:
                raise FatalTeacherError("budget_exhausted", f"request budget of {c.max_requests} spent")
            tokens = self._counts["prompt_tokens"] + self._counts["completion_tokens"]
            if c.max_tokens is not None and tokens >= c.max_tokens:
                raise FatalTeacherError("budget_exhausted", f"token budget of {c.max_tokens} spent")
            self._counts["http_requests"] += 1

    def _count(self, **deltas: int) -> None:
        with self._lock:
            self._counts.update(deltas)

    def usage(self) -> dict[str, float]:
        """Counters; ``cost_usd`` only when prices apply (given, or OpenAI's endpoint at gpt-5-mini's)."""
        with self._lock:
            out: dict[str, float] = dict(self._counts)
        out.setdefault("http_requests", 0)
        out.setdefault("prompt_tokens", 0)
        out.setdefault("completion_tokens", 0)
        prices = self.config.prices()
        if prices is not None:
            out["cost_usd"] = out["prompt_tokens"] / 1e6 * prices[0] + out["completion_tokens"] / 1e6 * prices[1]
        return out

    def _scrub(self, text: str) -> str:
        return text.replace(self._secret, "***") if self._secret else text

    # --- requests ----------------------------------------------------------------------------------------

    def _delay(self, attempt: int, retry_after: float | None) -> float:
        c = self.config
        if retry_after is not None:
            return min(retry_after, c.backoff_max) * (1.0 + 0.1 * self._rng.random())
        return min(c.backoff_max, c.backoff_base * 2.0**attempt) * (0.5 + 0.5 * self._rng.random())

    def _classify(self, exc: Exception) -> tuple[str, float | None]:
        """(kind, Retry-After) for a retryable failure; raises TeacherError for one that is not."""
        o = self._openai
        if isinstance(exc, o.APITimeoutError):
            return "timeout", None
        if isinstance(exc, o.APIConnectionError):
            return "connection", None
        if isinstance(exc, o.AuthenticationError | o.PermissionDeniedError):
            raise FatalTeacherError("auth", self._scrub(f"the endpoint refused the API key: {exc}"))
        if isinstance(exc, o.NotFoundError):
            raise FatalTeacherError("not_found", self._scrub(f"model or URL not found: {exc}"))
        if isinstance(exc, o.APIStatusError):
            status = exc.status_code
            wait = retry_after_seconds(exc.response.headers)
            if status == 429:
                return "rate_limited", wait
            if status == 400 and _CONTEXT_ERROR.search(str(exc)):
                self._learn_context(str(exc))
                raise TeacherError("context_length", self._scrub(_one_line(exc))[:300])
            if status >= 500 or status in RETRY_STATUS:
                return "server_error", wait
            raise TeacherError(f"http_{status}", self._scrub(_one_line(exc))[:300])
        raise TeacherError("bad_response", self._scrub(f"{type(exc).__name__}: {_one_line(exc)}")[:300])

    def _learn_context(self, message: str) -> None:
        match = _CONTEXT_SIZE.search(message)
        if match and self.config.context_window is None:
            size = int(next(g for g in match.groups() if g))
            with self._lock:
                self._context = size if self._context is None else min(self._context, size)

    def _refused(self, exc: Exception, mode: str) -> bool:
        """Whether ``exc`` is the server refusing structured mode ``mode`` under ``auto`` (then it is dropped)."""
        o = self._openai
        if self.config.structured != "auto" or mode == "none" or not isinstance(exc, o.APIStatusError):
            return False
        message = str(exc).lower()
        if exc.status_code not in REFUSAL_STATUS or _CONTEXT_ERROR.search(message):
            return False
        if not any(word in message for word in REFUSAL_WORDS[mode]):
            return False  # a server error that is not about the field: retried as usual
        with self._lock:
            if self._modes and self._modes[0] == mode:
                self._modes.pop(0)
                self._counts[f"structured_refused_{mode}"] += 1
                after = self._modes[0] if self._modes else "none (free text)"
                log.warning("the server refused %s answers (HTTP %s); using %s", mode, exc.status_code, after)
        return True

    def _kwargs(self, messages: Sequence[dict[str, str]], tag: str, answer: Answer | None, mode: str) -> dict:
        c = self.config
        kw: dict = {"model": c.model, "messages": list(messages), "temperature": c.sampling_temperature}
        if c.reasoning_effort is not None:
            kw["reasoning_effort"] = c.reasoning_effort
        cap = c.max_completion_tokens
        if cap is None and c.loopback and answer is not None:
            cap = reply_token_budget(answer)
        if cap:  # OpenAI wants max_completion_tokens (and refuses max_tokens for reasoning models); others max_tokens
            kw["max_completion_tokens"] = cap
            if not c.openai:
                kw["max_tokens"] = cap
        body: dict = {}
        if answer is not None:
            response_format, body = request_fields(mode, answer)
            if response_format is not None:
                kw["response_format"] = response_format
        if c.extra_body:
            extra = expand_extra_body(c.extra_body, answer) if answer is not None else _plain(c.extra_body)
            body = {**body, **extra}
        if body:
            kw["extra_body"] = body
        # lets a server (or a test) tell the K samples of one prompt apart; ignored by real endpoints
        kw["extra_headers"] = {"X-Mapl-Request": tag}
        return kw

    def ask(self, request: Request) -> Reply:
        query = request.query
        answer = answer_for(query.strategy, query.outputs, len(request.batch))
        return self.chat(request.prompt.messages, f"{request.prompt.hash}:{request.sample}", answer)

    def chat(self, messages: Sequence[dict[str, str]], tag: str = "", answer: Answer | None = None) -> Reply:
        """One chat completion (constrained to ``answer`` where the server allows), with retries and accounting."""
        attempt = 0
        while True:
            mode = self.structured_mode if answer is not None else "none"
            kwargs = self._kwargs(messages, tag, answer, mode)
            self._take_budget()
            try:
                resp = self._client.chat.completions.create(**kwargs)
            except Exception as exc:  # every SDK error is classified; nothing escapes unclassified
                if answer is not None and self._refused(exc, mode):
                    continue  # the next mode at once: a refusal is not a server in trouble
                kind, wait = self._classify(exc)
                self._count(**{f"error_{kind}": 1})
                if attempt == self.config.max_retries:
                    raise TeacherError(kind, f"gave up after {attempt + 1} attempts ({_one_line(exc)[:200]})") from None
                self._count(retries=1)
                self._sleep(self._delay(attempt, wait))
                attempt += 1
                continue
            return self._reply(resp)

    def _reply(self, resp) -> Reply:
        usage = getattr(resp, "usage", None)
        pt = int(getattr(usage, "prompt_tokens", 0) or 0)
        ct = int(getattr(usage, "completion_tokens", 0) or 0)
        choice = resp.choices[0] if getattr(resp, "choices", None) else None
        text = (choice.message.content or "") if choice is not None and choice.message else ""
        finish = getattr(choice, "finish_reason", None)
        self._count(replies=1, prompt_tokens=pt, completion_tokens=ct, **({"no_usage": 1} if usage is None else {}))
        if finish == "length":
            self._count(finish_length=1)
        return Reply(text=text, prompt_tokens=pt, completion_tokens=ct, finish_reason=finish)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def _plain(extra: dict) -> dict:
    """An extra body without the per-batch placeholders (for requests that are not preference answers)."""
    return {k: v for k, v in extra.items() if v not in (SCHEMA_PLACEHOLDER, GRAMMAR_PLACEHOLDER)}
