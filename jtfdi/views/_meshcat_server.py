"""The live view's MeshCat server: meshcat's own, bound to one interface, and gone with its owner.

meshcat's `zmqserver` serves its page on every interface (`0.0.0.0` and `[::]`)
while it prints a 127.0.0.1 address, and it outlives a killed owner. This
runs the same bridge with the web server bound to `--host` (loopback unless
asked), the command channel on loopback always, and exits within half a
second once `--parent` is no longer its parent (the owner died, even by
SIGKILL). Started by `jtfdi.views.viz.Viewer`; prints `zmq_url=` and `web_url=`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from typing import Any


def _bridge(host: str) -> Any:
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        def make_app(self) -> Any:
            app = super().make_app()
            listen = app.listen

            def bound(port: int, **kwargs: Any) -> Any:
                return listen(port, address=host, **kwargs)

            app.listen = bound
            return app

    bridge = Bridge(host="127.0.0.1")
    shown = f"[{host}]" if ":" in host else host
    bridge.web_url = f"http://{shown}:{bridge.fileserver_port}/static/"
    return bridge


def main(argv: list[str] | None = None) -> None:
    """Serve until the parent goes away (or SIGTERM)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--parent", type=int, required=True)
    args = parser.parse_args(argv)
    import tornado.ioloop

    bridge = _bridge(args.host)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)

    def orphaned() -> None:
        if os.getppid() != args.parent:
            bridge.ioloop.stop()

    tornado.ioloop.PeriodicCallback(orphaned, 500).start()
    with contextlib.suppress(KeyboardInterrupt):
        bridge.run()
    sys.exit(0)


if __name__ == "__main__":
    main()
