"""Start-up of `knots serve` and `knots demo`: the port is checked first, the URL printed once it answers."""

from __future__ import annotations

import errno
import socket
import threading

import typer

from app.core.errors import InputError


def base_url(host: str, port: int) -> str:
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def reachable_host(host: str) -> str:
    """Where this machine reaches a server bound to `host` (a wildcard address: its loopback)."""
    return {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(host, host)


def check_port_free(host: str, port: int) -> None:
    """Refuse a port another program listens on, before anything is printed as being served there."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds it
        try:
            probe.bind((host, port))
        except OSError as exc:
            in_use = exc.errno == errno.EADDRINUSE
            reason = "is in use (another server?)" if in_use else f"cannot be used: {exc}"
            raise InputError(
                f"{base_url(host, port)} {reason}; choose another --port", field="port"
            ) from None


def announce_when_answering(base: str, message: str) -> threading.Event:
    """Print `message` once the server answers HTTP at `base`; setting the returned event stops waiting."""
    stop = threading.Event()

    def wait_then_print() -> None:
        import httpx

        while not stop.is_set():
            try:
                # Any answer (401 with login on) means the app, not just the socket, is up.
                if httpx.get(f"{base}/api/surveys", timeout=2.0).status_code < 500:
                    typer.echo(message)
                    return
            except httpx.HTTPError:
                pass
            stop.wait(0.1)

    threading.Thread(target=wait_then_print, name="knots-announce", daemon=True).start()
    return stop
