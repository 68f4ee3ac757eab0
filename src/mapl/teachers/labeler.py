"""Labeling pairs: batches of pairs -> prompts -> K answers each (cached) -> majority vote -> label store.

The text path, for a teacher that writes replies. Per (query, batch of pairs) a job asks K samples; each
sample's reply is cached the moment it arrives, then parsed; an incomplete reply is re-asked (at most
``max_reasks`` times, each re-ask its own cached conversation) and the most complete answer is kept. A reply the
parser cannot read (too large, or a parser failure) is marked so in the store: a rerun re-asks instead of
reading it again. When all K samples of a job are in, the votes are written in one transaction. A job with a
sample that got no reply at all (the transport gave up) writes nothing and is recorded as failed, so that a
later run asks just the missing samples. Requests run in a thread pool of the teacher's ``concurrency``; only
this thread touches the store.

Fitting the model's context: a request refused for its context length (``context_length``) splits its batch in
halves, each a new job (the same halves on every run, so a rerun finds their replies in the cache); a single pair
that does not fit fails with the server's reason. A re-ask that would not fit the teacher's known
``context_window`` is not sent, and a re-ask that gets no answer keeps the sample's best answer so far: neither
throws away the batch's other answers.

The direct path, for a teacher that computes its answers (``DirectTeacher``: the rule teacher): batches of up
to ``DIRECT_BATCH`` pairs, K calls of ``teacher.answers`` each, and the same vote and label rows; no prompt is
rendered and nothing goes to the reply cache (asking again is free and gives the same answers). A label's
``prompt_hash`` is then :func:`answers_hash` of the query, the teacher's settings and the batch's pair ids.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from mapl.objectives.prompts import MAX_ECHO_CHARS, PairBatch, Prompt, Query, reask, render
from mapl.store.label_store import LabelRows, LabelStore
from mapl.teachers.parsing import MISSING, RECOVERED_KINDS, TOO_LARGE, ParseResult, parse_reply
from mapl.teachers.structured import answer_for, reply_token_budget
from mapl.teachers.teacher import FatalTeacherError, Reply, Request, Teacher, TeacherError, computes_answers
from mapl.teachers.votes import Votes, vote

log = logging.getLogger("mapl.teachers")
UNREADABLE = "unreadable_reply"  # the parser failed on it: marked in the store and never read again
DIRECT_BATCH = 10_000  # pairs per call of a teacher that computes its answers: no prompt to keep short
CONTEXT_LENGTH = "context_length"  # the TeacherError kind of a prompt the model's context cannot hold
REASK_TOKENS = 80  # the follow-up message of a re-ask, in tokens (it is about 200 characters)
CHARS_PER_TOKEN = 1.5  # a low bound (prompts measured 1.5-3.7 with SmolLM2), for replies without token counts
DETAIL_CHARS = 300


@dataclass(frozen=True)
class LabelSettings:
    votes: int = 3  # K answers per batch (the paper studies 1, 3, 5)
    batch_size: int = 20  # pairs per request (a teacher that computes its answers takes DIRECT_BATCH)
    max_reasks: int = 2  # follow-ups after an unusable reply, per sample
    overwrite: bool = False  # re-vote pairs that already have a label (from cached replies where possible)
    progress: bool = False  # tqdm bar on stderr


@dataclass
class LabelSummary:
    """What a labeling call did; ``lines()`` renders it for people."""

    batches: int = 0
    batches_done: int = 0
    batches_skipped: int = 0  # already labeled before this call
    batches_failed: int = 0
    requests: int = 0  # teacher calls answered in this call (re-asks included, HTTP retries not)
    cache_hits: int = 0  # replies served from the store instead
    reasks: int = 0
    reasks_skipped: int = 0  # not sent: the conversation would not fit the context window
    reask_failures: Counter = field(default_factory=Counter)  # re-asks that got no answer (best answer kept)
    splits: int = 0  # batches halved because the prompt did not fit the context window
    labels_written: int = 0
    pairs_without_label: int = 0  # (pair, objective) with no usable vote, failed batches included
    reply_issues: Counter = field(default_factory=Counter)
    transport_failures: Counter = field(default_factory=Counter)
    teacher: dict = field(default_factory=dict)
    stopped: str = ""
    seconds: float = 0.0

    @property
    def refused(self) -> bool:
        """Stopped because the endpoint refused the key or does not know the model: asking again will not help."""
        return self.stopped.startswith(("auth", "not_found"))

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        for name in ("reply_issues", "transport_failures", "reask_failures"):
            out[name] = dict(out[name])
        return out

    def _token_line(self) -> str:
        t = self.teacher
        pt, ct = int(t.get("prompt_tokens", 0)), int(t.get("completion_tokens", 0))
        line = f"tokens: {pt} in, {ct} out"
        if self.seconds > 0 and pt + ct:
            line += f" ({(pt + ct) / self.seconds:.0f} tokens/s"
            if self.labels_written:
                line += f", {self.seconds / self.labels_written:.2f} s per pair-objective label"
            line += ")"
        if "cost_usd" in t:
            line += f"; cost: ${t['cost_usd']:.4f}"
        return line

    def lines(self) -> list[str]:
        t = self.teacher
        out = [
            f"batches: {self.batches_done} labeled, {self.batches_skipped} already done, "
            f"{self.batches_failed} failed, of {self.batches}",
            f"requests: {self.requests} answered, {self.cache_hits} from cache, {self.reasks} re-asks"
            + (
                f", {int(t['http_requests'])} HTTP ({int(t.get('retries', 0))} retries)" if "http_requests" in t else ""
            ),
            f"labels written: {self.labels_written}; pair-objectives left without a label: {self.pairs_without_label}",
        ]
        if "prompt_tokens" in t:
            out.append(self._token_line())
        if self.splits or self.reasks_skipped:
            out.append(f"context window: {self.splits} batches split in halves, {self.reasks_skipped} re-asks not sent")
        refused = [k[len("structured_refused_") :] for k, v in t.items() if k.startswith("structured_refused_") and v]
        if refused:
            out.append(f"structured answers refused by the server (fell back): {', '.join(sorted(refused))}")
        errors = {k[6:]: int(v) for k, v in t.items() if k.startswith("error_") and v}
        counters = (
            ("reply issues", self.reply_issues),
            ("re-asks without an answer (best answer kept)", self.reask_failures),
            ("gave up", self.transport_failures),
        )
        for title, counter in counters:
            if counter:
                out.append(f"{title}: " + ", ".join(f"{k} {v}" for k, v in sorted(counter.items())))
        if errors:
            out.append(
                "HTTP errors: "
                + ", ".join(f"{k} {v}" for k, v in sorted(errors.items()))
                + f" ({int(t.get('retries', 0))} retried)"
            )
        if self.stopped:
            out.append(f"stopped early: {self.stopped}")
        out.append(f"time: {self.seconds:.1f} s")
        return out


@dataclass
class _Job:
    query: Query
    batch: PairBatch
    prompt: Prompt
    model: str
    slots: list[_Slot] = field(default_factory=list)
    closed: bool = False
    split: bool = False  # replaced by two jobs of half the pairs each

    @property
    def finished(self) -> bool:
        return all(s.state != "open" for s in self.slots)


@dataclass
class _Slot:
    job: _Job
    sample: int
    prompt: Prompt
    attempt: int = 0
    best: ParseResult | None = None
    state: str = "open"  # open -> answered | failed | aborted
    error: str = ""
    detail: str = ""  # why it failed, for the store's failures row


class Labeler:
    """Labels pairs of a store with one teacher under some queries; call :meth:`label` as often as needed."""

    def __init__(
        self, store: LabelStore, teacher: Teacher, queries: Sequence[Query], settings: LabelSettings | None = None
    ) -> None:
        self.store, self.teacher, self.queries = store, teacher, list(queries)
        self.settings = settings or LabelSettings()
        if self.settings.votes < 1 or self.settings.batch_size < 1 or self.settings.max_reasks < 0:
            raise ValueError("votes and batch_size must be >= 1, max_reasks >= 0")
        teacher.check(self.queries)

    def label(self, pair_ids: np.ndarray) -> LabelSummary:
        """Label the stored pairs ``pair_ids`` for every query; returns what happened.

        Batches are the consecutive runs of ``batch_size`` pairs of ``pair_ids`` (``DIRECT_BATCH`` for a teacher
        that computes its answers), so the same call after a crash rebuilds the same batches, and the same
        prompts, whose replies it finds in the cache.
        """
        started = time.perf_counter()
        s = LabelSummary()
        self._summary = s
        pair_ids = np.asarray(pair_ids, np.int64)
        direct = computes_answers(self.teacher)
        size = DIRECT_BATCH if direct else self.settings.batch_size
        size = min(size, getattr(self.teacher, "max_pairs", None) or size)  # a teacher may want fewer per request
        chunks = [pair_ids[i : i + size] for i in range(0, len(pair_ids), size)]
        s.batches = len(chunks) * len(self.queries)
        settings = {**self.settings.__dict__, "queries": [q.name for q in self.queries], "pairs": len(pair_ids)}
        settings |= getattr(self.teacher, "settings", lambda: {"teacher": self.teacher.name})()
        settings["answers"] = f"direct, {size} pairs per call" if direct else f"text, {size} pairs per request"
        self._run_id = self.store.start_run(settings)
        usage_before = self.teacher.usage()
        bar = tqdm(total=s.batches, unit="batch", disable=not self.settings.progress, dynamic_ncols=True)
        self._bar = bar
        try:
            if direct:
                self._label_direct(chunks)
            else:
                self._loop(self._jobs(chunks))
        finally:
            bar.close()
            s.teacher = _delta(self.teacher.usage(), usage_before)
            s.seconds = time.perf_counter() - started
            self.store.finish_run(self._run_id, s.as_dict())
            for line in s.lines():
                log.info(line)
        return s

    # --- jobs --------------------------------------------------------------------------------------------

    def _pending(self, query: Query, chunk: np.ndarray) -> bool:
        """Whether the batch needs labeling; one whose pairs all have every output's label is counted skipped."""
        done = [self.store.labeled(chunk, out, query.strategy, self.teacher.model) for out in query.outputs]
        if self.settings.overwrite or not all(d.all() for d in done):
            return True
        self._summary.batches_skipped += 1
        self._bar.update()
        return False

    def _jobs(self, chunks: list[np.ndarray]) -> Iterator[_Job]:
        for query in self.queries:
            for chunk in chunks:
                if self._pending(query, chunk):
                    yield self._job(query, chunk)

    def _job(self, query: Query, chunk: np.ndarray) -> _Job:
        batch = self.store.pair_batch(chunk)
        prompt = render(query, batch)
        job = _Job(query, batch, prompt, self.teacher.cache_model(query))
        job.slots = [_Slot(job, k, prompt) for k in range(self.settings.votes)]
        return job

    def _split(self, job: _Job, ready: deque[_Slot]) -> None:
        """Replace a job whose prompt does not fit the context by two jobs of half its pairs, asked first."""
        s = self._summary
        job.split = job.closed = True
        for slot in job.slots:
            if slot.state == "open":
                slot.state = "aborted"
        for slot in [x for x in ready if x.job is job]:
            ready.remove(slot)
        s.splits += 1
        s.batches += 1
        self._bar.total = s.batches
        ids = job.batch.pair_ids
        log.info("%s: %d pairs do not fit the context window, asking %d and %d", job.query.name, len(ids),
                 len(ids) // 2, len(ids) - len(ids) // 2)  # fmt: skip
        for part in reversed((ids[: len(ids) // 2], ids[len(ids) // 2 :])):
            if not self._pending(job.query, part):
                continue
            half = self._job(job.query, part)
            ready.extendleft(reversed([slot for slot in half.slots if self._from_cache(slot)]))
            self._maybe_finish(half)

    def _loop(self, jobs: Iterator[_Job]) -> None:
        ready: deque[_Slot] = deque()
        in_flight: dict[Future, _Slot] = {}
        concurrency = max(1, int(self.teacher.concurrency))
        pool = ThreadPoolExecutor(concurrency, thread_name_prefix="mapl-teacher") if concurrency > 1 else None
        exhausted, interrupted = False, False
        try:
            while True:
                while not exhausted and not self._summary.stopped and len(ready) < 2 * concurrency:
                    job = next(jobs, None)
                    if job is None:
                        exhausted = True
                        break
                    ready.extend(slot for slot in job.slots if self._from_cache(slot))
                    self._maybe_finish(job)
                if self._summary.stopped:
                    for slot in ready:
                        self._close(slot, "aborted")
                    ready.clear()
                if not ready and not in_flight:
                    break
                if pool is None:
                    slot = ready.popleft()
                    self._outcome(slot, self._ask(slot), ready)
                    continue
                while ready and len(in_flight) < concurrency:
                    slot = ready.popleft()
                    in_flight[pool.submit(self._ask, slot)] = slot
                done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for future in done:
                    self._outcome(in_flight.pop(future), future.result(), ready)
        except BaseException:
            interrupted = True  # e.g. Ctrl-C: do not wait for requests in flight
            raise
        finally:
            if pool is not None:
                pool.shutdown(wait=not interrupted, cancel_futures=True)

    # --- one sample --------------------------------------------------------------------------------------

    def _ask(self, slot: _Slot) -> Reply | TeacherError:
        """Runs in a worker thread: the teacher's answer, or the error that stopped it (never raises)."""
        request = Request(slot.job.query, slot.job.batch, slot.sample, slot.prompt)
        return _guarded(lambda: self.teacher.ask(request))

    def _unanswered(self, error: TeacherError) -> str:
        """Count a request that got no answer; the state its sample takes: aborted (the run stops) or failed."""
        s = self._summary
        if isinstance(error, FatalTeacherError):
            s.stopped = s.stopped or f"{error.kind}: {error}"
            return "aborted"
        s.transport_failures[error.kind] += 1
        log.warning("request failed (%s): %s", error.kind, error)
        return "failed"

    def _outcome(self, slot: _Slot, result: Reply | TeacherError, ready: deque[_Slot]) -> None:
        s = self._summary
        if isinstance(result, TeacherError):
            if slot.job.split:
                return  # its pairs are being asked in halves
            if slot.attempt > 0 and not isinstance(result, FatalTeacherError):
                s.reask_failures[result.kind] += 1  # the sample keeps the best answer it got
                log.warning("re-ask failed (%s), keeping the best answer: %s", result.kind, result)
                self._close(slot, "answered")
                return
            if result.kind == CONTEXT_LENGTH and len(slot.job.batch) > 1:
                self._split(slot.job, ready)
                return
            slot.error, slot.detail = result.kind, " ".join(str(result).split())[:DETAIL_CHARS]
            self._close(slot, self._unanswered(result))
            return
        s.requests += 1
        self.store.put_reply(slot.job.model, slot.prompt.hash, slot.sample, result)
        if slot.job.split:
            return  # answered after its batch was split: cached, not used
        if not self._consume(slot, result) and self._from_cache(slot):
            ready.appendleft(slot)  # finish started jobs first

    def _from_cache(self, slot: _Slot) -> bool:
        """Replay cached replies for this slot; True when it still needs a request."""
        while slot.state == "open":
            cached = self.store.get_reply(slot.job.model, slot.prompt.hash, slot.sample)
            if cached is None:
                return True
            self._summary.cache_hits += 1
            self._consume(slot, cached)
        return False

    def _consume(self, slot: _Slot, reply: Reply) -> bool:
        """Parse a reply into the slot; True when the slot is settled, else its prompt is now a re-ask."""
        query, n = slot.job.query, len(slot.job.batch)
        result = self._read(slot, reply.text)
        for issue in result.issues:
            self._summary.reply_issues[issue] += 1
        if slot.best is None or result.found > slot.best.found:
            slot.best = result
        if result.complete or slot.attempt >= self.settings.max_reasks:
            self._close(slot, "answered")
            return True
        if not self._reask_fits(slot, reply):
            self._summary.reasks_skipped += 1
            log.info("not re-asking for %s: the conversation would not fit the context window", query.name)
            self._close(slot, "answered")
            return True
        bad = [i for i in result.issues if i not in RECOVERED_KINDS]
        log.info("re-asking (%s) for %s", ", ".join(bad) or "incomplete", query.name)
        slot.attempt += 1
        self._summary.reasks += 1
        slot.prompt = reask(slot.prompt, reply.text, result.reason, query, n)
        return False

    def _reask_fits(self, slot: _Slot, reply: Reply) -> bool:
        """Whether the re-ask after ``reply`` (prompt, quoted reply, follow-up, answer) fits the known context."""
        window = getattr(self.teacher, "context_window", None)
        if not window:
            return True  # unknown: the server's refusal, if any, keeps the best answer
        query = slot.job.query
        prompt = reply.prompt_tokens or sum(len(m["content"]) for m in slot.prompt.messages) / CHARS_PER_TOKEN
        echo = min(len(reply.text), MAX_ECHO_CHARS) / CHARS_PER_TOKEN
        if reply.completion_tokens:
            echo = min(echo, reply.completion_tokens)
        answer = reply_token_budget(answer_for(query.strategy, query.outputs, len(slot.job.batch)))
        return prompt + echo + REASK_TOKENS + answer <= window

    def _read(self, slot: _Slot, text: str) -> ParseResult:
        """The reply's answers; one that cannot be read is marked so, and no later run reads it again."""
        key = (slot.job.model, slot.prompt.hash, slot.sample)
        outputs, n = slot.job.query.outputs, len(slot.job.batch)
        reason = self.store.unusable_reason(*key)
        if reason is None:
            try:
                result = parse_reply(text, n, outputs)
            except Exception as exc:  # a parser bug must cost one answer, not the run
                reason = f"{UNREADABLE} ({type(exc).__name__})"
            else:
                if TOO_LARGE not in result.issues:
                    return result
                reason = TOO_LARGE
            self.store.mark_unusable(*key, reason)
            log.warning("reply marked unusable (%s) for %s", reason, slot.job.query.name)
        kind = TOO_LARGE if reason == TOO_LARGE else UNREADABLE
        return ParseResult(np.full((len(outputs), n), MISSING, np.int8), [kind])

    def _close(self, slot: _Slot, state: str) -> None:
        slot.state = state
        self._maybe_finish(slot.job)

    # --- one batch ---------------------------------------------------------------------------------------

    def _maybe_finish(self, job: _Job) -> None:
        if job.closed or not job.finished:
            return
        job.closed = True
        states = {slot.state for slot in job.slots}
        if "aborted" in states:
            return  # stopped early: a later run asks the rest
        self._bar.update()
        if "failed" in states:
            kinds = ",".join(sorted({slot.error for slot in job.slots if slot.error}))
            detail = "; ".join(dict.fromkeys(slot.detail for slot in job.slots if slot.detail))
            self._fail(job.query, job.batch, job.prompt.hash, kinds, detail[:DETAIL_CHARS])
            return
        answers = np.stack([slot.best.values for slot in job.slots], axis=0)  # (K, outputs, n)
        issues = sorted({issue for slot in job.slots for issue in slot.best.issues})
        self._write(job.query, job.batch, job.prompt.hash, answers, "reply issues: " + ", ".join(issues))

    def _fail(self, query: Query, batch: PairBatch, prompt_hash: str, kinds: str, detail: str = "") -> None:
        """A batch with a sample that got no answer: no labels, a failure row (with the reason), counted."""
        s = self._summary
        s.batches_failed += 1
        s.pairs_without_label += len(batch) * len(query.outputs)
        self.store.record_failure(self._run_id, query.name, prompt_hash, batch.pair_ids, kinds, detail)

    def _write(self, query: Query, batch: PairBatch, prompt_hash: str, answers: np.ndarray, detail: str = "") -> None:
        """Vote the K samples' answers (K, outputs, n) and store the labels of one batch."""
        s = self._summary
        rows = [self._rows(query, batch, prompt_hash, j, vote(answers[:, j])) for j in range(len(query.outputs))]
        s.labels_written += self.store.write_labels(rows, overwrite=self.settings.overwrite)
        unvoted = np.stack([r.counts.sum(axis=1) == 0 for r in rows])  # (outputs, n)
        s.pairs_without_label += int(unvoted.sum())
        if unvoted.any():
            pairs = batch.pair_ids[unvoted.any(axis=0)]
            self.store.record_failure(self._run_id, query.name, prompt_hash, pairs, "no_valid_answer", detail)
        if unvoted.all():
            s.batches_failed += 1
        else:
            s.batches_done += 1
        self._bar.set_postfix(req=s.requests, cache=s.cache_hits, failed=s.batches_failed, refresh=False)

    def _rows(self, query: Query, batch: PairBatch, prompt_hash: str, j: int, votes: Votes) -> LabelRows:
        return LabelRows(
            pair_ids=batch.pair_ids,
            objective=query.outputs[j],
            query=query.strategy,
            model=self.teacher.model,
            label=votes.label,
            soft=votes.soft,
            counts=votes.counts,
            samples=self.settings.votes,
            teacher=self.teacher.name,
            prompt_hash=prompt_hash,
            temperature=self.teacher.temperature,
            run_id=self._run_id,
        )

    # --- the direct path ---------------------------------------------------------------------------------

    def _label_direct(self, chunks: list[np.ndarray]) -> None:
        for chunk in chunks:  # chunk by chunk, so that every query uses the features read once
            batch = None
            with self.store.batch():  # one commit per chunk: a computed answer costs nothing to redo
                for query in self.queries:
                    if self._summary.stopped:
                        return  # a later run asks the rest
                    if self._pending(query, chunk):
                        batch = self.store.pair_batch(chunk) if batch is None else batch
                        self._direct_batch(query, batch)

    def _direct_batch(self, query: Query, batch: PairBatch) -> None:
        """K calls of the teacher's ``answers`` for one batch, voted and stored as the text path does."""
        prompt_hash = answers_hash(query, self.teacher.cache_model(query), batch.pair_ids)
        samples = []
        for k in range(self.settings.votes):
            got = _guarded(lambda k=k: self._answers(query, batch, k))
            if isinstance(got, TeacherError):
                if self._unanswered(got) == "failed":
                    self._bar.update()
                    self._fail(query, batch, prompt_hash, got.kind, str(got)[:DETAIL_CHARS])
                return  # the other samples would not make a label: nothing is cached to reuse
            self._summary.requests += 1
            samples.append(got)
        self._bar.update()
        self._write(query, batch, prompt_hash, np.stack(samples))

    def _answers(self, query: Query, batch: PairBatch, sample: int) -> np.ndarray:
        """One sample's answers (outputs, n) from a teacher that computes them."""
        got = self.teacher.answers(query, batch, sample)  # type: ignore[attr-defined]
        values = np.stack([np.asarray(got[out]) for out in query.outputs])
        if values.shape != (len(query.outputs), len(batch)):
            raise ValueError(f"answers of shape {values.shape} for {len(query.outputs)} outputs x {len(batch)} pairs")
        return values


def answers_hash(query: Query, model: str, pair_ids: np.ndarray) -> str:
    """The ``prompt_hash`` of labels from computed answers: the query, the teacher's settings, the pairs."""
    head = f"{query.strategy}:{','.join(query.outputs)}:{model}\0".encode()
    return hashlib.sha256(head + np.asarray(pair_ids, "<i8").tobytes()).hexdigest()[:32]


def _guarded(call: Callable[[], Reply | np.ndarray]) -> Reply | np.ndarray | TeacherError:
    """The teacher's answer, or the error that stopped it (never raises)."""
    try:
        return call()
    except TeacherError as exc:
        return exc
    except Exception as exc:  # a broken teacher must not kill the run or lose other replies
        return TeacherError("teacher_crashed", f"{type(exc).__name__}: {exc}")


def _delta(after: dict[str, float], before: dict[str, float]) -> dict[str, float]:
    """Teacher counters for this call only (a teacher may serve several calls)."""
    return {k: v - before.get(k, 0) for k, v in after.items()}
