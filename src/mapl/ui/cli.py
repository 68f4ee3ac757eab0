"""``mapl ui RUN_DIR``: serve the inspection and labelling page of one run."""

from __future__ import annotations

import argparse
import getpass
from pathlib import Path

from mapl.arg_types import port_number
from mapl.errors import ConfigError
from mapl.help_format import DefaultsHelpFormatter
from mapl.store.label_store import RUN_STORE_FILE


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "ui",
        help="a local web page to inspect every labelled pair and to label pairs yourself",
        description=(
            "Serve a page over one run's label store: rounds and pairs with filters, each pair's prompt, replies, "
            "votes and feature plots, a labelling mode (keys 1 / 2 / e / s) that adds your labels to the store as "
            "teacher 'human', and the agreement between teachers. Listens on 127.0.0.1 unless told otherwise."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("run", nargs="?", type=Path, help="run folder holding labels.sqlite")
    p.add_argument("--store", type=Path, help="a label store file (instead of RUN/labels.sqlite)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=port_number, default=8765, help="port (0: any free one)")
    p.add_argument("--who", default=None, help="your name, kept with your labels (default: the login name)")
    p.add_argument("--allow-remote", action="store_true", help="allow a --host that is not a loopback address")
    p.set_defaults(func=run_ui)


def run_ui(args: argparse.Namespace) -> int:
    from mapl.ui.server import make_server

    if args.store is None and args.run is None:
        raise ConfigError("give a run folder or --store FILE")
    store = args.store or args.run / RUN_STORE_FILE
    run_dir = args.run if args.run is not None else store.parent
    who = args.who or _login()
    server = make_server(store, run_dir, args.host, args.port, who, args.allow_remote)
    print(f"mapl ui: {store} at {server.url} (labels as human:{who}; Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        server.store.close()
    return 0


def _login() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "me"
