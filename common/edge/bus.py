"""Zenoh at the edge: shared CLI options, session configuration, and a callback inbox.

Callbacks run on Zenoh's threads; they only push ``(key, payload, kind)`` into an
:class:`Inbox` that the node's own thread drains, so a slow or failing handler
never blocks Zenoh's threads.  :func:`node_session` opens a node's session with
its :class:`Declarations`, undeclared in reverse order when the node stops.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import queue
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import zenoh

__all__ = ["add_zenoh_args", "make_config", "Inbox", "LEASE_MS", "serve_queries", "Declarations", "node_session",
           "open_session", "BusUnreachable", "reports_unreachable"]

#: Liveliness lease: a hung (SIGSTOPped) node disappears after about 0.75 s.
LEASE_MS = 1000

log = logging.getLogger("uwb.bus")


def add_zenoh_args(p: argparse.ArgumentParser, default_connect: str = "tcp/127.0.0.1:7447") -> None:
    """The shared Zenoh options of every node."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--mode", choices=["client", "peer", "router"], default="client")
    g.add_argument("--connect", action="append", default=None,
                   help=f"endpoint to connect to (repeatable; default {default_connect})")
    g.add_argument("--listen", action="append", default=None, help="endpoint to listen on (repeatable)")
    g.add_argument("--config", type=Path, help="a Zenoh JSON5 configuration file (options above override it)")
    p.set_defaults(_default_connect=default_connect)


def make_config(args=None, *, mode: str | None = None, connect=None, listen=None, config: Path | None = None,
                multicast: bool = False) -> zenoh.Config:
    """A Zenoh configuration from CLI args or keywords; multicast scouting off by default."""
    if args is not None:
        mode = mode or args.mode
        # a configuration file names its own endpoints (the secured profile's TLS one)
        connect = connect if connect is not None else (args.connect or (
            [args._default_connect] if args.mode == "client" and not args.config else []))
        listen = listen if listen is not None else (args.listen or [])
        config = config or args.config
    conf = zenoh.Config.from_file(str(config)) if config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode or "client"))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    return conf


class Inbox:
    """A bounded queue fed by Zenoh callbacks; the node thread reads it."""

    def __init__(self, maxsize: int = 10000):
        self.q: queue.Queue = queue.Queue(maxsize)
        self.dropped = 0

    def callback(self, tag: str):
        def on_sample(sample) -> None:
            try:
                self.q.put_nowait((tag, str(sample.key_expr), sample.payload.to_bytes(), sample.kind))
            except queue.Full:
                self.dropped += 1
        return on_sample

    def get(self, timeout: float):
        try:
            return self.q.get(timeout=timeout)
        except queue.Empty:
            return None


def serve_queries(queryable, stop, answer, idle_s: float = 0.01) -> None:
    """Answer a channel-handler queryable on the calling thread until ``stop`` is set.

    ``answer(query)`` replies; run this in a daemon thread of the node.
    """
    while not stop.is_set():
        try:
            q = queryable.try_recv()
        except Exception:          # the queryable was undeclared: the node is closing
            return
        if q is None:
            time.sleep(idle_s)
            continue
        answer(q)


class Declarations:
    """What a node declared (publishers, subscribers, queryables, liveliness tokens),
    undeclared in reverse order when the ``with`` block ends, whatever ended it.

    An entity that fails to undeclare (its session is already closing) is logged at
    debug level and the rest are still undeclared.
    """

    def __init__(self):
        self._items: list = []

    def add(self, entity):
        """Keep ``entity`` for undeclaring and return it."""
        self._items.append(entity)
        return entity

    def __enter__(self) -> "Declarations":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def close(self) -> None:
        """Undeclare everything kept, newest first."""
        while self._items:
            ent = self._items.pop()
            try:
                ent.undeclare()
            except Exception as e:          # noqa: BLE001 - closing: nothing else to do
                log.debug("undeclaring %s: %s", type(ent).__name__, e)


class BusUnreachable(RuntimeError):
    """No Zenoh router answered on the endpoints a client was given."""


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """``zenoh.open``, with a failure to reach any endpoint as :class:`BusUnreachable`
    (one line: the endpoints and Zenoh's reason), not a traceback from the runtime."""
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        try:
            where = json.loads(conf.get_json("connect/endpoints"))
        except Exception:              # noqa: BLE001 - only for the message
            where = "the configured endpoints"
        reason = str(exc).split(" at /")[0]
        raise BusUnreachable(f"no Zenoh router answered on {where}: {reason}") from None


def reports_unreachable(main):
    """A command-line ``main(argv)`` that, when no router answers, says so in one line
    on stderr and returns 1 instead of ending in a traceback."""
    @functools.wraps(main)
    def wrapper(*args, **kw):
        try:
            return main(*args, **kw)
        except BusUnreachable as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    return wrapper


@contextmanager
def node_session(args=None, **kw):
    """``(session, declarations)``: a node's Zenoh session from its CLI ``args`` (or
    :func:`make_config`'s keywords), its declarations undeclared before it closes.
    :class:`BusUnreachable` when no router answers."""
    with open_session(make_config(args, **kw)) as session, Declarations() as decl:
        yield session, decl
