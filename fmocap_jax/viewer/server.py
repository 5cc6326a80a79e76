"""The page's server: viser on a free local port, announced on stderr.

viser (https://github.com/nerfstudio-project/viser) serves a three.js client bundled inside its wheel
(one `index.html`, no CDN: the page loads nothing from the internet) and keeps a websocket per open
page, so a scene built in Python (meshes, images, GUI controls, plots) is pushed to every browser
that opens the address, including one on another machine through a forwarded port.
"""

from __future__ import annotations

import contextlib
import io
import socket
import sys

from ..errors import FmocapError

__all__ = ["DEFAULT_PORT", "free_port", "serving_line", "start_server"]

DEFAULT_PORT = 8080
PORT_TRIES = 50
"""How many ports from the asked one are tried before giving up."""


def _port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, port))
        except OSError:
            return False
    return True


def free_port(port: int, host: str = "127.0.0.1") -> int:
    """`port` if nothing listens there, else the next free one (up to `PORT_TRIES` tried).

    Raises:
      FmocapError: `port` is outside 1..65535, or none of the ports tried is free.
    """
    if not 0 < port < 65536:
        raise FmocapError(f"--port must be 1-65535, got {port}")
    for candidate in range(port, min(port + PORT_TRIES, 65536)):
        if _port_is_free(host, candidate):
            return candidate
    raise FmocapError(f"no free port in {port}-{min(port + PORT_TRIES, 65536) - 1}: pass another --port")


def serving_line(port: int, host: str = "127.0.0.1") -> str:
    """The one line both commands print on stderr: `serving on http://127.0.0.1:N/`."""
    return f"serving on http://{host}:{port}/"


def start_server(port: int = DEFAULT_PORT, host: str = "127.0.0.1"):
    """A `viser.ViserServer` on `port` or the next free port; says on stderr when the port was taken,
    then prints `serving_line`. Returns `(server, port)`.

    Raises:
      FmocapError: viser is not installed (the `view` extra), or no port is free.
    """
    try:
        import viser
    except ImportError as exc:
        raise FmocapError(f"the browser view needs viser ({exc}): pip install 'fmocap_jax[view]'") from None
    chosen = free_port(port, host)
    if chosen != port:
        print(f"fmocap: port {port} is taken: using {chosen}", file=sys.stderr)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner of its own on stdout
        server = viser.ViserServer(host=host, port=chosen, verbose=False)
    server.gui.configure_theme(show_share_button=False)  # viser's share link goes through the internet
    print(serving_line(chosen, host), file=sys.stderr, flush=True)
    return server, chosen
