"""The LLM teacher: chat completions from any OpenAI-compatible endpoint through the ``openai`` SDK.

The SDK's own retries are off (``max_retries=0``); this module retries 429, 408/409, 5xx, timeouts and dropped
connections itself, with exponential backoff and jitter, waiting at least what a ``Retry-After`` header asks.
A per-run budget caps HTTP requests and tokens. The API key comes from ``MAPL_LLM_API_KEY`` or
``OPENAI_API_KEY`` and lives only in the client object: it is never stored, logged or put in an error message.
"""

from __future__ import annotations

import email.utils
import os
import random
import threading
import time
import urllib.parse
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

from mapl.errors import ConfigError
from mapl.prefs.prompts import Query
from mapl.prefs.teacher import FatalTeacherError, Reply, Request, TeacherError

DEFAULT_MODEL = "gpt-5-mini"
KEY_VARIABLES = ("MAPL_LLM_API_KEY", "OPENAI_API_KEY")
# USD per 1M tokens; the defaults are OpenAI's list prices for gpt-5-mini when this was written: set your own.
DEFAULT_PRICE_INPUT = 0.25
DEFAULT_PRICE_OUTPUT = 2.00
RETRY_STATUS = (408, 409)  # besides 429 and 5xx


@dataclass(frozen=True)
class LLMConfig:
    """Endpoint, sampling, retry, budget and price settings (no secrets: the key is read from the environment)."""

    model: str = DEFAULT_MODEL
    base_url: str | None = None  # None: the SDK's default (OpenAI), or OPENAI_BASE_URL
    timeout: float = 120.0  # seconds per HTTP request
    max_retries: int = 6
    backoff_base: float = 1.0  # seconds; doubles per retry
    backoff_max: float = 60.0
    concurrency: int = 8
    temperature: float | None = None  # None: the model's default (reasoning models accept only that)
    max_completion_tokens: int | None = None
    reasoning_effort: str | None = None
    max_requests: int | None = None  # per-run budget on HTTP requests (retries included)
    max_tokens: int | None = None  # per-run budget on prompt + completion tokens
    price_input: float = DEFAULT_PRICE_INPUT
    price_output: float = DEFAULT_PRICE_OUTPUT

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
        self._client = openai.OpenAI(base_url=config.base_url, api_key=key, timeout=config.timeout, max_retries=0)
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()

    model = property(lambda self: self.config.model)
    temperature = property(lambda self: self.config.temperature)
    concurrency = property(lambda self: self.config.concurrency)

    def cache_model(self, query: Query) -> str:
        """Model name plus the sampling settings that change answers (not the URL: a moved server keeps its cache)."""
        c = self.config
        settings = {
            "temperature": c.temperature,
            "reasoning_effort": c.reasoning_effort,
            "max_completion_tokens": c.max_completion_tokens,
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
        with self._lock:
            out: dict[str, float] = dict(self._counts)
        out.setdefault("http_requests", 0)
        pt, ct = out.get("prompt_tokens", 0), out.get("completion_tokens", 0)
        out["cost_usd"] = pt / 1e6 * self.config.price_input + ct / 1e6 * self.config.price_output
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
            if status >= 500 or status in RETRY_STATUS:
                return "server_error", wait
            raise TeacherError(f"http_{status}", self._scrub(str(exc))[:300])
        raise TeacherError("bad_response", self._scrub(f"{type(exc).__name__}: {exc}")[:300])

    def _kwargs(self, messages: Sequence[dict[str, str]], tag: str) -> dict:
        c = self.config
        kw: dict = {"model": c.model, "messages": list(messages)}
        for key in ("temperature", "max_completion_tokens", "reasoning_effort"):
            if getattr(c, key) is not None:
                kw[key] = getattr(c, key)
        # lets a server (or a test) tell the K samples of one prompt apart; ignored by real endpoints
        kw["extra_headers"] = {"X-Mapl-Request": tag}
        return kw

    def ask(self, request: Request) -> Reply:
        return self.chat(request.prompt.messages, f"{request.prompt.hash}:{request.sample}")

    def chat(self, messages: Sequence[dict[str, str]], tag: str = "") -> Reply:
        """One chat completion, with this teacher's retries, backoff, budget and accounting."""
        kwargs = self._kwargs(messages, tag)
        for attempt in range(self.config.max_retries + 1):
            self._take_budget()
            try:
                resp = self._client.chat.completions.create(**kwargs)
            except Exception as exc:  # every SDK error is classified; nothing escapes unclassified
                kind, wait = self._classify(exc)
                self._count(**{f"error_{kind}": 1})
                if attempt == self.config.max_retries:
                    raise TeacherError(kind, f"gave up after {attempt + 1} attempts") from None
                self._count(retries=1)
                self._sleep(self._delay(attempt, wait))
                continue
            return self._reply(resp)
        raise AssertionError("unreachable")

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
