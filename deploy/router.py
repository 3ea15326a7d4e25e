"""A Zenoh router for one host of a site (``python deploy/router.py``).

    python deploy/router.py --listen tcp/10.0.0.1:7447 [--connect tcp/10.0.0.2:7447 ...]
    python deploy/router.py --config site-secrets/router.json5      # the secured profile

A site spread over several hosts runs one router on each, each listening on its
host's address and connecting to the others' (Zenoh routers route between
themselves); every node connects to the router of its own host
(``--connect tcp/<its host>:7447``). A router that loses a peer keeps trying to
reach it and routes again when the link heals. Stops on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from common.edge.bus import LEASE_MS  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="deploy/router.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    ap.add_argument("--connect", action="append", default=[], help="another host's router (repeatable)")
    ap.add_argument("--config", type=Path, help="a Zenoh router configuration (the options above add to it)")
    args = ap.parse_args(argv)
    if not args.listen and not args.config:
        ap.error("give --listen ENDPOINT (or --config FILE)")
    try:
        conf = zenoh.Config.from_file(str(args.config)) if args.config else zenoh.Config()
        conf.insert_json5("mode", json.dumps("router"))
        if args.listen:
            conf.insert_json5("listen/endpoints", json.dumps(args.listen))
        if args.connect:
            conf.insert_json5("connect/endpoints", json.dumps(args.connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        session = zenoh.open(conf)
    except Exception as exc:             # a bad file, an endpoint in use: one line, not a traceback
        print(f"error: cannot start the router: {str(exc).split(' at /')[0]}", file=sys.stderr)
        return 2
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    print(f"router up: listening on {args.listen or 'the configured endpoints'}, connecting to {args.connect}",
          flush=True)
    done.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
