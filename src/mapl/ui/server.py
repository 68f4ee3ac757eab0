"""The HTTP server of ``mapl ui``: a fixed set of routes over one run's store, loopback only by default.

Safe by construction: GET serves the package's own static files and JSON built from the store, nothing from the
file system by path; the one write is POST /api/label with a strictly checked JSON body. Requests whose Host is
not the address the server was started for are refused (DNS rebinding), and every response says nosniff; the
page runs under a Content-Security-Policy that allows only its own script and style files.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from mapl.errors import ConfigError
from mapl.store.label_store import LabelStore
from mapl.ui.clips import ClipThread, ClipUnavailable
from mapl.ui.view import RunView

log = logging.getLogger("mapl.ui")
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/style.css": ("style.css", "text/css; charset=utf-8"),
}
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; media-src 'self'; connect-src 'self'; "
    "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
MAX_BODY = 1024  # bytes of a label POST
LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _open_view(store_path: Path, run_dir: Path | None, who: str) -> RunView:
    store = LabelStore.open(store_path)
    try:
        return RunView(store, run_dir, who)
    except BaseException:
        store.close()
        raise


class StoreThread:
    """Runs every call on one thread that owns the store (an SQLite connection belongs to its opening thread)."""

    def __init__(self, store_path: Path, run_dir: Path | None, who: str) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mapl-ui-store")
        try:
            self.view: RunView = self._pool.submit(_open_view, store_path, run_dir, who).result()
        except BaseException:
            self._pool.shutdown()
            raise

    def call(self, fn: Callable[[RunView], Any]) -> Any:
        return self._pool.submit(fn, self.view).result()

    def close(self) -> None:
        self._pool.submit(lambda: self.view.store.close()).result()
        self._pool.shutdown()


class UIServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(
        self, address: tuple[str, int], store: StoreThread, allowed_hosts: set[str] | None, clips: ClipThread
    ) -> None:
        super().__init__(address, Handler)
        self.store, self.clips = store, clips
        self.allowed_hosts = allowed_hosts  # None: any Host header (only when listening on every address)

    def server_close(self) -> None:
        super().server_close()
        self.clips.close()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/"


def make_server(
    store_path: Path, run_dir: Path | None, host: str = "127.0.0.1", port: int = 0, who: str = "me",
    allow_remote: bool = False,
) -> UIServer:  # fmt: skip
    """A server (not yet serving) for one store; refuses a non-loopback ``host`` unless ``allow_remote``."""
    if not is_loopback(host) and not allow_remote:
        raise ConfigError(f"--host {host} is not a loopback address; add --allow-remote to serve it to others")
    if not store_path.is_file():
        raise ConfigError(f"{store_path}: no label store there")
    store = StoreThread(store_path, run_dir, who)
    try:
        server = UIServer((host, port), store, set(), ClipThread(run_dir))
    except OSError as exc:
        store.close()
        raise ConfigError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None
    bound = server.server_address[1]
    names = {host, *LOOPBACK_NAMES, "127.0.0.1", "[::1]"} if is_loopback(host) else {host}
    server.allowed_hosts = {f"{n}:{bound}" for n in names} | {f"[{host}]:{bound}"}
    if _unspecified(host):  # 0.0.0.0 with --allow-remote: reached under names it cannot know
        server.allowed_hosts = None
    return server


def _unspecified(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_unspecified
    except ValueError:
        return False


class Handler(BaseHTTPRequestHandler):
    server: UIServer
    server_version = "mapl-ui"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the terminal shows the URL only
        pass

    # --- responses ---------------------------------------------------------------------------------------

    def _send(self, status: int, body: bytes, ctype: str, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        headers = {"Content-Type": ctype, "Content-Length": str(len(body)), "X-Content-Type-Options": "nosniff",
                   "Cache-Control": "no-store", "Referrer-Policy": "no-referrer", **(extra or {})}  # fmt: skip
        for k, v in headers.items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, payload: Any) -> None:
        self._send(status, json.dumps(payload, allow_nan=False).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message})

    def _host_ok(self) -> bool:
        allowed = self.server.allowed_hosts
        if allowed is not None and self.headers.get("Host", "") not in allowed:
            self._error(421, "unexpected Host header")
            return False
        return True

    # --- routes ------------------------------------------------------------------------------------------

    def do_GET(self) -> None:
        if self._host_ok():
            self._guarded(self._get)

    def do_POST(self) -> None:
        if self._host_ok():
            self._guarded(self._post)

    def _guarded(self, route: Callable[[], None]) -> None:
        try:
            route()
        except Exception as exc:  # a bug: one JSON line for the page, never a traceback to the browser
            log.exception("mapl ui: %s %s failed", self.command, urlsplit(self.path).path)
            self._error(500, f"internal error ({type(exc).__name__})")

    def _get(self) -> None:
        url = urlsplit(self.path)
        if url.path in STATIC:
            name, ctype = STATIC[url.path]
            body = resources.files("mapl.ui").joinpath("static", name).read_bytes()
            extra = {"Content-Security-Policy": CSP, "X-Frame-Options": "DENY"} if name.endswith(".html") else {}
            return self._send(200, body, ctype, extra)
        routes: dict[str, Callable[[RunView], Any]] = {
            "/api/summary": RunView.summary,
            "/api/pairs": RunView.pairs,
            "/api/agreement": RunView.agreement,
        }
        if url.path in routes:
            return self._json(200, self.server.store.call(routes[url.path]))
        if url.path == "/api/pair":
            ids = parse_qs(url.query).get("id", [])
            if len(ids) != 1 or not ids[0].isdigit():
                return self._error(400, "give one numeric id")
            try:
                return self._json(200, self.server.store.call(lambda v: v.pair(int(ids[0]))))
            except KeyError:
                return self._error(404, "no such pair")
        if url.path == "/api/clip":
            return self._clip(parse_qs(url.query).get("traj", []))
        self._error(404, "not found")

    def _clip(self, ids: list[str]) -> None:
        """One trajectory's MP4, rendered on first request; 404 with the reason when there is none."""
        if len(ids) != 1 or not ids[0].isdigit():
            return self._error(400, "give one numeric trajectory id")
        traj_id = int(ids[0])
        try:
            qpos, stride, terrain_type = self.server.store.call(lambda v: v.joint_states(traj_id))
        except KeyError:
            return self._error(404, "no clip: this trajectory was stored without its joint states")
        try:
            body = self.server.clips.clip(traj_id, qpos, stride, terrain_type)
        except ClipUnavailable as exc:
            return self._error(404, str(exc))
        self._send(200, body, "video/mp4", {"Cache-Control": "private, max-age=600"})

    do_HEAD = do_GET

    def _post(self) -> None:
        if urlsplit(self.path).path != "/api/label":
            return self._error(404, "not found")
        origin = self.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != self.headers.get("Host"):
            return self._error(403, "cross-origin request")
        if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            return self._error(415, "send application/json")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            return self._error(411, "Content-Length required")
        if not 0 < length <= MAX_BODY:
            return self._error(413, "body too large")
        try:
            body = json.loads(self.rfile.read(length))
            result = self.server.store.call(lambda v: v.add_label(body))
        except (ValueError, ConfigError) as exc:  # JSONDecodeError is a ValueError
            return self._error(400, str(exc))
        self._json(200, result)

    def _refuse(self) -> None:
        self._error(405, "method not allowed")

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse
