"""``mapl loopback``: a local OpenAI-compatible endpoint answered by the rule teacher."""

from __future__ import annotations

from pathlib import Path

from mapl.arg_types import port_number
from mapl.errors import ConfigError
from mapl.files import read_text


def register(subparsers) -> None:
    """Add ``mapl loopback`` to the ``mapl`` parser."""
    p = subparsers.add_parser(
        "loopback",
        help="serve a local OpenAI-compatible endpoint answered by the rule teacher (dry runs of the LLM path)",
        description=(
            "A loopback chat-completions server on 127.0.0.1 for trying the LLM path without a model: preference "
            "requests are answered by the rule teacher (no mistakes), reward-code requests (--method llm-reward) "
            "with the contents of --code-reply. Point --llm-base-url at the printed URL. Stop with Ctrl-C."
        ),
    )
    p.add_argument("--port", type=port_number, default=8765)
    p.add_argument("--code-reply", type=Path, help="file whose text answers requests for reward code")
    p.add_argument("--delay", type=float, default=0.0, help="seconds before every answer (model latency)")
    p.set_defaults(func=_loopback)


def _loopback(args) -> int:
    import time

    from mapl.dev.loopback import LoopbackLLM

    code = None
    if args.code_reply is not None:
        code = read_text(args.code_reply, "--code-reply file")
        if not code.strip():
            raise ConfigError(f"--code-reply file {args.code_reply} is empty")
    with LoopbackLLM(delay=args.delay, code_reply=code, port=args.port) as server:
        print(f"loopback OpenAI-compatible server at {server.base_url} (Ctrl-C stops it)", flush=True)
        while True:
            time.sleep(3600)
